"""Formal specs of the host-link parser (:class:`hdl.io.link.FrameParser`), run by
:mod:`hdl.formal`.

Every spec drives the parser's inputs from ``AnySeq`` (any byte, any time, ``request.ready``
free) under one assumption: **no byte in the cycle right after a byte.** The UART receiver
delivers one byte per 10 bit times (434 cycles per bit at 115 200 Bd and 50 MHz), so the
assumption is far weaker than the real line; without it the parser drops a byte that arrives
in its one-cycle CHECK state, uncounted (noted in the report of issue 11).

The properties are stated on the parser's ports plus a checker in the spec:

* a **history** of the last ``max_payload + 5`` bytes received, each with a flag "the gap
  before it was at most ``timeout_cycles``";
* ``since``, the cycles since the last byte (saturating at ``timeout_cycles + 1``);
* ``frame_bytes`` and ``frame_crc``: the number of bytes received since the parser last took a
  byte while hunting, and the checker's own CRC-16 over them (:func:`crc16_value`, a bitwise
  implementation independent of :class:`amaranth.lib.crc.Processor`, which the parser uses).
  Only the parser's HUNT state is trusted here, not its idea of a SYNC or of a frame's end.

**CRC** (``check="crc"``): whenever the parser presents a new request (valid rises, or the
payload changes while valid, or a request follows an accepted one in the same cycle), the
last ``length + 5`` bytes received were SYNC, command, length, the request's payload bytes and
two CRC bytes; exactly ``length + 4`` bytes came after that SYNC and their CRC (the CRC bytes
included) is 0, the residue of CRC-16/IBM-3740, which holds exactly when the received CRC
matches the bytes before it; no gap after the SYNC exceeded the timeout; the command is known
and ``length`` is the one :data:`~hdl.io.link_format.REQUEST_LENGTH` gives it. A request held
unchanged was checked when it was new. So every request acted on is a frame received whole
with a valid CRC.

**Lock-up** (``check="lockup"``): ``timeout_cycles + 1`` cycles without a byte always leave the
parser in HUNT (waiting for SYNC), whatever came before, and ``rx.ready`` is always high. The
bound is tight (:class:`LinkCover` reaches a parser still inside a frame after
``timeout_cycles`` silent cycles). Without silence, a frame is over (the parser has left its
frame states) by the ``max_payload + 4``-th byte after the byte that started it.

**Counters** (``check="counters"``): every counter of :data:`~hdl.io.link.COUNTERS` never
decreases, steps by at most 1 per cycle and stays at ``2**16 - 1`` once there.

k-induction needs invariants that tie the parser's registers to the checker (a state reached
after a long gap cannot be told from an unreachable one within k steps otherwise): for each FSM
state, the history bytes equal the bytes the parser holds (SYNC, command, length, the payload
so far, the CRC bytes), the CRC register equals the CRC of those bytes, and the parser's
inter-byte counter equals ``since - 1``. These invariants are asserted (so proved) alongside
each property; they read the parser's internal registers by name (:func:`parser_internals`),
so a rename in :mod:`hdl.io.link` stops these specs with a ``KeyError`` naming the register.

Parameters and what they cover: ``timeout_cycles = 16`` (the smallest the parser accepts; the
timeout only sets the width of the idle counter and the constant it is compared with, and the
invariant ``idle == since - 1`` holds for any value, so the proof's depth does not grow with it:
:data:`BOARD_TIMEOUT_CYCLES` repeats the lock-up proof at the board's value), ``max_payload =
8`` (the default, :data:`~hdl.io.link_format.MAX_REQUEST_PAYLOAD`, the one the board builds: the
proof covers exactly the buffer the board has, LENGTH bytes 7 and 8 that no command uses
included). The commands and their lengths are the real ones.
"""

from amaranth import Cat, Const, Elaboratable, Fragment, Module, Signal, Value
from amaranth.asserts import AnySeq
from amaranth.hdl import Assert, Assume, Cover

from gen.checks import check_one_of
from hdl._validating import validating

from . import link_format as fmt
from .link import COUNTERS, FrameParser

__all__ = ["TIMEOUT_CYCLES", "BOARD_TIMEOUT_CYCLES", "MAX_PAYLOAD", "PROVE_DEPTH", "COVER_DEPTH",
           "SATURATION_COVER_DEPTH", "CRC_POLY", "CRC_INIT", "crc16", "crc16_value",
           "parser_internals", "LinkSpec", "LinkCover", "CounterSaturationCover"]

TIMEOUT_CYCLES = 16
#: hdl.board's inter-byte timeout: 30 bit times at 115 200 Bd from 50 MHz (divider 434).
BOARD_TIMEOUT_CYCLES = 30 * 434
MAX_PAYLOAD = fmt.MAX_REQUEST_PAYLOAD
#: k of the k-induction. With the invariants every link property is 1-inductive (measured:
#: all close at k = 1); run at 2 so that a change needing one more step still closes.
PROVE_DEPTH = 2
#: The longest request (SET_TARGETS, 11 bytes) at one byte every 2 cycles ends at step 20;
#: CHECK at 21, the request is presented at 22. Two back-to-back START frames (the overrun
#: cover) need 21 steps.
COVER_DEPTH = 24
SATURATION_COVER_DEPTH = 24
#: Bytes of a frame besides its payload: SYNC, COMMAND, LENGTH, CRC_HI, CRC_LO.
FRAME_OVERHEAD = 5

#: CRC-16/IBM-3740 written out from :mod:`hdl.io.link_format`'s description, independently of
#: :class:`amaranth.lib.crc.Processor` (which the parser uses): the checker must not share the
#: parser's CRC implementation, or a fault in it would hide.
CRC_POLY = 0x1021
CRC_INIT = 0xFFFF


def crc16(data):
    """CRC-16/IBM-3740 of ``data`` (bytes), bitwise, MSB first: the reference for tests."""
    crc = CRC_INIT
    for byte in data:
        for bit in reversed(range(8)):
            feedback = ((crc >> 15) ^ (byte >> bit)) & 1
            crc = ((crc << 1) & 0xFFFF) ^ (CRC_POLY if feedback else 0)
    return crc


def _crc16_terms(n_bytes, init):
    """Run the bitwise algorithm of :func:`crc16` on symbols instead of bits.

    Each register bit is an affine function over GF(2): ``(constant, frozenset of inputs)``,
    an input being ``("byte", k, bit)`` or ``("init", bit)``. Building the Amaranth expression
    from these flat sums, instead of step by step, keeps it linear in size: a step-by-step
    expression uses each register bit twice per step and grows as 2**(8 * n_bytes).
    """
    if isinstance(init, int):
        reg = [((init >> i) & 1, frozenset()) for i in range(16)]
    else:
        reg = [(0, frozenset({("init", i)})) for i in range(16)]
    for k in range(n_bytes):
        for bit in reversed(range(8)):
            top_const, top_terms = reg[15]
            feedback = (top_const, top_terms ^ {("byte", k, bit)})
            reg = [(0, frozenset())] + reg[:15]
            for i in range(16):
                if (CRC_POLY >> i) & 1:
                    reg[i] = (reg[i][0] ^ feedback[0], reg[i][1] ^ feedback[1])
    return reg


def crc16_value(values, crc=CRC_INIT):
    """CRC-16/IBM-3740 of a sequence of 8-bit Amaranth values (oldest first), same algorithm
    as :func:`crc16`, starting from ``crc`` (an int, or a 16-bit value: a CRC so far)."""
    values = [Value.cast(v) for v in values]
    init = crc if isinstance(crc, int) else Value.cast(crc)
    bits = []
    for const, terms in _crc16_terms(len(values), init):
        inputs = [values[t[1]][t[2]] if t[0] == "byte" else init[t[1]] for t in sorted(terms)]
        parity = Cat(*inputs).xor() if inputs else Const(0, 1)
        bits.append(parity ^ const)
    return Cat(*bits)


def parser_internals(parser, platform=None):
    """Elaborate ``parser``; return its fragment and the registers the invariants need.

    Amaranth has no hierarchical references, but a signal can be read anywhere once one holds
    it: the registers are found by name among the left-hand sides of the parser's ``sync``
    statements (``_lhs_signals`` is Amaranth's own helper for that), the FSM's state codes from
    the fragment's generated ``fsm``, the CRC register as the CRC processor's ``crc`` port.

    Returns
    -------
    fragment : Fragment
        To be added as the submodule (elaborating the parser twice would build it twice).
    regs : dict
        ``command``, ``length``, ``index``, ``buffer``, ``idle``, ``state``, ``crc`` signals and
        ``encoding`` (FSM state name -> code).
    """
    fragment = Fragment.get(parser, platform)
    lhs = {}
    for statement in fragment.statements.get("sync", ()):
        for sig in statement._lhs_signals():
            lhs.setdefault(sig.name, sig)
    regs = {name: lhs[name] for name in ("command", "length", "index", "buffer", "idle")}
    regs["state"] = lhs["fsm_state"]
    regs["encoding"] = dict(fragment.find_generated("fsm").encoding)
    crc_unit = fragment.find_subfragment("crc").origins[0]
    regs["crc"] = crc_unit.crc
    return fragment, regs


class _Harness:
    """The parser with free inputs, the checker (history, ``since``, the frame's byte count and
    CRC) and the invariants."""

    def __init__(self, m, parser, platform):
        self.parser = p = parser
        fragment, self.regs = parser_internals(parser, platform)
        m.submodules.parser = fragment
        self.timeout = t = parser.timeout_cycles
        self.max_payload = parser.max_payload
        self.depth = parser.max_payload + FRAME_OVERHEAD

        self.got = got = Signal()
        self.byte = byte = Signal(8)
        m.d.comb += [got.eq(AnySeq(1)), byte.eq(AnySeq(8)), p.request.ready.eq(AnySeq(1)),
                     p.rx.valid.eq(got), p.rx.payload.eq(byte)]

        # Cycles since the last byte; at a byte it reads the gap before that byte.
        self.since = since = Signal(range(t + 2), init=t + 1)
        with m.If(got):
            m.d.sync += since.eq(1)
        with m.Elif(since != t + 1):
            m.d.sync += since.eq(since + 1)
        m.d.comb += Assume(~(got & (since == 1)))

        # h[0] is the newest byte; gap_ok[i]: the gap before h[i] was at most the timeout.
        self.h = [Signal(8, name=f"hist{i}") for i in range(self.depth)]
        self.gap_ok = [Signal(name=f"gap_ok{i}") for i in range(self.depth)]
        with m.If(got):
            m.d.sync += [self.h[0].eq(byte), self.gap_ok[0].eq(since <= t)]
            m.d.sync += [self.h[i].eq(self.h[i - 1]) for i in range(1, self.depth)]
            m.d.sync += [self.gap_ok[i].eq(self.gap_ok[i - 1]) for i in range(1, self.depth)]

        # The frame as the checker sees it: every byte the parser receives while hunting starts
        # a frame (only the parser's state is trusted here, not its idea of what a SYNC is);
        # the checker counts the bytes after it and runs its own CRC over them. At a request
        # the count must be the frame's length - 1 and the first byte a SYNC, so the CRC is
        # over exactly the last bytes received. (A CRC register per window of the history, with
        # no reference to the parser at all, was tried: its induction step must match 13 XOR
        # networks against the parser's under case splits, and neither z3 in 14 minutes nor
        # yices in 5 proved it; this form proves in seconds.)
        self.frame_crc = Signal(16, init=CRC_INIT)
        self.frame_bytes = Signal(range(self.depth + 1))
        with m.If(got):
            with m.If(self.state_is("HUNT")):
                m.d.sync += [self.frame_crc.eq(CRC_INIT), self.frame_bytes.eq(0)]
            with m.Else():
                m.d.sync += self.frame_crc.eq(crc16_value([byte], self.frame_crc))
                with m.If(self.frame_bytes != self.depth):
                    m.d.sync += self.frame_bytes.eq(self.frame_bytes + 1)

        # One-cycle-delayed copies of the request port, to tell a new request from a held one.
        self.past_valid = Signal()   # the first cycle has no past
        self.past_req_valid = Signal()
        self.past_req_ready = Signal()
        self.past_req = Signal.like(p.request.payload.as_value())
        m.d.sync += [self.past_valid.eq(1), self.past_req_valid.eq(p.request.valid),
                     self.past_req_ready.eq(p.request.ready),
                     self.past_req.eq(p.request.payload.as_value())]
        self.new = new = Signal()
        m.d.comb += new.eq(p.request.valid & (
            ~self.past_valid | ~self.past_req_valid | self.past_req_ready
            | (p.request.payload.as_value() != self.past_req)))

        self._invariants(m)

    def state_is(self, name):
        return self.regs["state"] == self.regs["encoding"][name]

    def _frame_so_far(self, m, condition, n_after_sync, length, tag):
        """Assert, under ``condition``, that the newest ``n_after_sync + 1`` history bytes are
        SYNC, command, length and the first payload bytes the parser holds, gaps in time."""
        r = self.regs
        n = n_after_sync
        expected = {n: fmt.SYNC}
        if n >= 1:
            expected[n - 1] = r["command"]
        if n >= 2:
            expected[n - 2] = r["length"]
        for j in range(max(0, min(n - 2, length))):
            expected[n - 3 - j] = r["buffer"][8 * j:8 * j + 8]
        for position, value in expected.items():
            m.d.comb += Assert(~condition | (self.h[position] == value),
                               f"invariant {tag}: history byte {position}")
        gaps = [self.gap_ok[i] for i in range(n)]
        if gaps:
            m.d.comb += Assert(~condition | Cat(*gaps).all(), f"invariant {tag}: gaps")
        m.d.comb += Assert(~condition | (self.frame_bytes == n), f"invariant {tag}: byte count")
        if n:
            # The parser's CRC register holds the CRC of the n bytes after SYNC.
            m.d.comb += Assert(~condition | (self.regs["crc"] == self.frame_crc),
                               f"invariant {tag}: crc")
        else:
            m.d.comb += Assert(~condition | (self.frame_crc == CRC_INIT),
                               f"invariant {tag}: crc not started")

    def _invariants(self, m):
        r = self.regs
        t = self.timeout
        enc = r["encoding"]
        in_frame = Signal()
        m.d.comb += in_frame.eq(~self.state_is("HUNT") & ~self.state_is("CHECK"))
        m.d.comb += [
            Assert(r["state"] < len(enc), "invariant: state code valid"),
            Assert((self.since >= 1) & (self.since <= t + 1), "invariant: since in range"),
            Assert(~in_frame | ((self.since <= t) & (r["idle"] == self.since - 1)),
                   "invariant: idle counter is the gap so far"),
            Assert(in_frame | (r["idle"] == 0), "invariant: idle counter 0 outside frames"),
            Assert(~self.state_is("CHECK") | (self.since == 1), "invariant: CHECK after byte"),
        ]
        self._frame_so_far(m, self.state_is("COMMAND"), 0, 0, "COMMAND")
        s = self.state_is("LENGTH")
        self._frame_so_far(m, s, 1, 0, "LENGTH")

        s = self.state_is("PAYLOAD")
        m.d.comb += Assert(~s | ((r["length"] >= 1) & (r["length"] <= self.max_payload)
                                 & (r["index"] < r["length"])), "invariant PAYLOAD: index")
        for i in range(self.max_payload):
            c = s & (r["index"] == i)
            self._frame_so_far(m, c, 2 + i, i, f"PAYLOAD {i}")

        for name, extra in (("CRC_HI", 0), ("CRC_LO", 1), ("CHECK", 2)):
            s = self.state_is(name)
            m.d.comb += Assert(~s | ((r["length"] <= self.max_payload)
                                     & (r["index"] == r["length"])), f"invariant {name}: index")
            for length in range(self.max_payload + 1):
                c = s & (r["length"] == length)
                self._frame_so_far(m, c, 2 + length + extra, length, f"{name} {length}")


#: Yosys commands that leave the counters' initial values free (a ``sby_script``).
_FREE_COUNTERS = tuple(f"setattr -unset init w:{name}" for name in COUNTERS)


def _check_request(m, harness):
    """The CRC property: a new request is the last frame received, whole and valid."""
    p = harness.parser
    req = p.request.payload
    known = Cat(*(req.command == int(cmd) for cmd in fmt.REQUEST_LENGTH)).any()
    m.d.comb += Assert(~harness.new | known, "crc: request has a known command")
    for cmd, length in fmt.REQUEST_LENGTH.items():
        c = harness.new & (req.command == int(cmd))
        frame = length + FRAME_OVERHEAD
        h = harness.h
        m.d.comb += Assert(~c | (req.length == length), f"crc: {cmd.name} length")
        expected = {frame - 1: Const(fmt.SYNC, 8), frame - 2: req.command,
                    frame - 3: Const(length, 8)}
        for j in range(length):
            expected[frame - 4 - j] = req.payload[j]
        for position, value in expected.items():
            m.d.comb += Assert(~c | (h[position] == value),
                               f"crc: {cmd.name} byte {frame - 1 - position} received")
        # The CRC of the bytes after SYNC, their own CRC bytes included, is 0 (the residue of
        # CRC-16/IBM-3740: no final XOR) exactly when the received CRC matches the others.
        m.d.comb += Assert(~c | ((harness.frame_bytes == frame - 1) & (harness.frame_crc == 0)),
                           f"crc: {cmd.name} crc ok")
        m.d.comb += Assert(~c | Cat(*harness.gap_ok[:frame - 1]).all(),
                           f"crc: {cmd.name} frame not interrupted")


def _check_lockup(m, harness):
    h = harness
    in_frame = ~h.state_is("HUNT") & ~h.state_is("CHECK")
    m.d.comb += [
        Assert(~(h.since == h.timeout + 1) | h.state_is("HUNT"),
               "lockup: hunting after timeout + 1 silent cycles"),
        Assert(~in_frame | (h.frame_bytes <= h.max_payload + 3),
               "lockup: a frame is over by its max_payload + 4-th byte"),
        Assert(h.parser.rx.ready, "lockup: rx always ready"),
    ]


def _counter_pasts(m, harness):
    pasts = {}
    for name in COUNTERS:
        counter = getattr(harness.parser, name)
        pasts[name] = past = Signal.like(counter, name=f"past_{name}")
        m.d.sync += past.eq(counter)
    return pasts


def _check_counters(m, harness):
    top = 2 ** 16 - 1
    for name, past in _counter_pasts(m, harness).items():
        counter = getattr(harness.parser, name)
        m.d.comb += [
            Assert(~harness.past_valid | (counter == past) | (counter == past + 1),
                   f"counters: {name} never decreases, steps by at most 1"),
            Assert(~harness.past_valid | (past != top) | (counter == top),
                   f"counters: {name} stays saturated"),
        ]


class LinkSpec(Elaboratable):
    """The parser with free inputs, the invariants and one group of properties.

    Parameters
    ----------
    check : str
        ``"crc"``, ``"lockup"`` or ``"counters"`` (module docstring).
    timeout_cycles, max_payload : int
        The parser's parameters (:class:`~hdl.io.link.FrameParser` validates them).
    parser_cls : type
        The parser class; tests pass deliberately broken subclasses to show that the property
        catches them.
    free_counter_init : bool
        Leave the counters' initial values free (as :class:`CounterSaturationCover` does), so
        a bounded check reaches saturation; for ``check="counters"`` only.
    """

    CHECKS = {"crc": _check_request, "lockup": _check_lockup, "counters": _check_counters}

    def __init__(self, *, check, timeout_cycles=TIMEOUT_CYCLES, max_payload=MAX_PAYLOAD,
                 parser_cls=FrameParser, free_counter_init=False):
        with validating(self):
            self.check = check_one_of("check", check, tuple(self.CHECKS))
            if free_counter_init and check != "counters":
                raise ValueError(f"free_counter_init = True is only for check='counters', "
                                 f"not check={check!r}")
            self.parser = parser_cls(timeout_cycles=timeout_cycles, max_payload=max_payload)
        self.sby_script = _FREE_COUNTERS if free_counter_init else ()

    def elaborate(self, platform):
        m = Module()
        harness = _Harness(m, self.parser, platform)
        self.CHECKS[self.check](m, harness)
        return m


class LinkCover(Elaboratable):
    """Covers: the properties of :class:`LinkSpec` are not vacuous.

    Reached within :data:`COVER_DEPTH` steps: each command presented as a request; each
    counter counting (a good frame, a CRC error, a length error, an unknown command, a
    timeout, a garbage byte, an overrun); a parser still in a frame after ``timeout_cycles``
    silent cycles and one still in a frame at its ``max_payload + 3``-th byte (both lock-up
    bounds are tight).
    """

    def __init__(self, *, timeout_cycles=TIMEOUT_CYCLES, max_payload=MAX_PAYLOAD):
        with validating(self):
            self.parser = FrameParser(timeout_cycles=timeout_cycles, max_payload=max_payload)

    def elaborate(self, platform):
        m = Module()
        h = _Harness(m, self.parser, platform)
        req = self.parser.request.payload
        for cmd in fmt.REQUEST_LENGTH:
            m.d.comb += Cover(h.new & (req.command == int(cmd)), f"cover: {cmd.name} request")
        for name in COUNTERS:
            m.d.comb += Cover(getattr(self.parser, name) != 0, f"cover: {name} counts")
        m.d.comb += Cover((h.since == h.timeout) & ~h.state_is("HUNT"),
                          "cover: in a frame after timeout silent cycles")
        m.d.comb += Cover(h.state_is("CRC_LO") & (h.frame_bytes == h.max_payload + 3),
                          "cover: in a frame at its max_payload + 3-th byte")
        return m


class CounterSaturationCover(Elaboratable):
    """Covers: each counter steps from ``2**16 - 2`` to ``2**16 - 1``.

    65 535 events from 0 are far beyond a bounded search, so the counters' initial values are
    left free (``sby_script``): a counter only counts, nothing in the parser reads it back, so a
    free start value adds traces but changes nothing else. The counter properties of
    :class:`LinkSpec` are asserted here too, along the traces found.
    """

    def __init__(self, *, timeout_cycles=TIMEOUT_CYCLES, max_payload=MAX_PAYLOAD):
        with validating(self):
            self.parser = FrameParser(timeout_cycles=timeout_cycles, max_payload=max_payload)
        self.sby_script = _FREE_COUNTERS

    def elaborate(self, platform):
        m = Module()
        h = _Harness(m, self.parser, platform)
        _check_counters(m, h)
        top = 2 ** 16 - 1
        for name, past in _counter_pasts(m, h).items():
            counter = getattr(self.parser, name)
            m.d.comb += Cover(h.past_valid & (past == top - 1) & (counter == top),
                              f"cover: {name} saturates")
        return m
