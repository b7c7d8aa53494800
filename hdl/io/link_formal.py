"""Formal specs of the host-link parser (:class:`hdl.io.link.FrameParser`), run by
:mod:`hdl.formal`.

Every spec drives the parser's inputs from ``AnySeq`` with no assumption: any byte, at any
time (bytes in consecutive cycles included, far denser than a UART's one byte per 10 bit
times), ``request.ready`` free. (Until issue 11 the specs assumed no byte in the cycle right
after a byte: the parser dropped a byte arriving in its one-cycle CHECK state, uncounted. It
now hunts in that cycle, and the accounting property below fails for the old parser.)

The properties are stated on the parser's ports plus a checker in the spec:

* a **history** of the last ``max_payload + 6`` bytes received, each with a flag "the gap
  before it was at most ``timeout_cycles``";
* ``since``, the cycles since the last byte (saturating at ``timeout_cycles + 1``);
* ``frame_bytes`` and ``frame_crc``: the number of bytes received since the parser last took a
  byte while hunting (in HUNT, or in CHECK, the cycle after a frame's last byte), and the
  checker's own CRC-16 over them (:func:`crc16_value`, a bitwise implementation independent
  of :class:`amaranth.lib.crc.Processor`, which the parser uses). Only the parser's hunting
  states are trusted here, not its idea of a SYNC or of a frame's end.

**CRC** (``check="crc"``): whenever the parser presents a new request (valid rises, or the
payload changes while valid, or a request follows an accepted one in the same cycle), the
last ``length + 5`` bytes received before the cycle of its CRC check (the cycle before the
request appears; a byte in it already belongs to what follows) were SYNC, command, length,
the request's payload bytes and two CRC bytes; exactly ``length + 4`` bytes came after that
SYNC and their CRC (the CRC bytes included) is 0, the residue of CRC-16/IBM-3740, which holds
exactly when the received CRC matches the bytes before it; no gap after the SYNC exceeded the
timeout; the command is known and ``length`` is the one
:data:`~hdl.io.link_format.REQUEST_LENGTH` gives it. A request held unchanged was checked when
it was new. So every request acted on is a frame received whole with a valid CRC.

**Lock-up** (``check="lockup"``): ``timeout_cycles + 1`` cycles without a byte always leave the
parser in HUNT (waiting for SYNC), whatever came before, and ``rx.ready`` is always high. The
bound is tight (:class:`LinkCover` reaches a parser still inside a frame after
``timeout_cycles`` silent cycles). Without silence, a frame is over (the parser has left its
frame states) by the ``max_payload + 4``-th byte after the byte that started it.

**Counters** (``check="counters"``): every counter of :data:`~hdl.io.link.COUNTERS` never
decreases, steps by at most 1 per cycle and stays at ``2**16 - 1`` once there.

**Accounting** (``check="accounting"``): every byte the parser receives is either part of a
frame that is emitted or counted by some counter. The checker runs a *reference framer*
written from :mod:`hdl.io.link_format` alone, which looks at nothing of the parser: hunting,
a SYNC opens a frame and any other byte is garbage; in a frame the second byte after SYNC is
LENGTH, above ``max_payload`` it ends the frame, else the frame ends with its
``LENGTH + 4``-th byte after SYNC; a frame with no byte for ``timeout_cycles`` cycles ends
there. It counts the garbage bytes and the frame ends it sees, and the spec asserts

* ``garbage_bytes`` equals the reference's garbage count (a garbage byte is counted in the
  cycle it arrives);
* ``frames_ok + crc_errors + length_errors + unknown_commands + timeouts`` equals the
  reference's count of frame ends, less one in the cycle of a CRC check (a frame that ended
  with its last byte is classified one cycle later): each frame is counted exactly once;
* ``frames_ok`` equals the requests taken (``valid & ready``) plus ``overruns`` plus the one
  still presented: every frame emitted is either consumed or counted as overrun.

So no byte is dropped uncounted, whatever the timing. These equalities hold while no counter
has saturated (assumed here; saturation is the counters property): a saturated counter reads
"at least ``2**16 - 1``".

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

from amaranth import Cat, Const, Elaboratable, Fragment, Module, Mux, Signal, Value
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
#: Bytes may come in consecutive cycles: the longest request (SET_TARGETS, 11 bytes) is
#: presented at step 12; the deepest cover, a parser still in a frame after ``timeout_cycles``
#: (16) silent cycles, is reached at step 17 (measured). 24 for margin.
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

        # h[0] is the newest byte; gap_ok[i]: the gap before h[i] was at most the timeout. One
        # byte more than a frame: a request is checked against the history as it was in the
        # cycle of its CRC check, and a byte may have come in that cycle (see ``_check_request``).
        self.h = [Signal(8, name=f"hist{i}") for i in range(self.depth + 1)]
        self.gap_ok = [Signal(name=f"gap_ok{i}") for i in range(self.depth + 1)]
        with m.If(got):
            m.d.sync += [self.h[0].eq(byte), self.gap_ok[0].eq(since <= t)]
            m.d.sync += [self.h[i].eq(self.h[i - 1]) for i in range(1, len(self.h))]
            m.d.sync += [self.gap_ok[i].eq(self.gap_ok[i - 1]) for i in range(1, len(self.h))]

        # The frame as the checker sees it: every byte the parser receives while hunting (HUNT,
        # or CHECK: the cycle after a frame's last byte) starts a frame (only the parser's
        # state is trusted here, not its idea of what a SYNC is); the checker counts the bytes
        # after it and runs its own CRC over them. At a request
        # the count must be the frame's length - 1 and the first byte a SYNC, so the CRC is
        # over exactly the last bytes received. (A CRC register per window of the history, with
        # no reference to the parser at all, was tried: its induction step must match 13 XOR
        # networks against the parser's under case splits, and neither z3 in 14 minutes nor
        # yices in 5 proved it; this form proves in seconds.)
        self.frame_crc = Signal(16, init=CRC_INIT)
        self.frame_bytes = Signal(range(self.depth + 1))
        with m.If(got):
            with m.If(self.state_is("HUNT") | self.state_is("CHECK")):
                m.d.sync += [self.frame_crc.eq(CRC_INIT), self.frame_bytes.eq(0)]
            with m.Else():
                m.d.sync += self.frame_crc.eq(crc16_value([byte], self.frame_crc))
                with m.If(self.frame_bytes != self.depth):
                    m.d.sync += self.frame_bytes.eq(self.frame_bytes + 1)

        # One-cycle-delayed copies of the request port, to tell a new request from a held one,
        # and of the frame checker, to see a request against the cycle of its CRC check.
        self.past_valid = Signal()   # the first cycle has no past
        self.past_req_valid = Signal()
        self.past_req_ready = Signal()
        self.past_req = Signal.like(p.request.payload.as_value())
        self.past_got = Signal()
        self.past_frame_crc = Signal.like(self.frame_crc)
        self.past_frame_bytes = Signal.like(self.frame_bytes)
        m.d.sync += [self.past_valid.eq(1), self.past_req_valid.eq(p.request.valid),
                     self.past_req_ready.eq(p.request.ready),
                     self.past_req.eq(p.request.payload.as_value()), self.past_got.eq(got),
                     self.past_frame_crc.eq(self.frame_crc),
                     self.past_frame_bytes.eq(self.frame_bytes)]
        self.new = new = Signal()
        m.d.comb += new.eq(p.request.valid & (
            ~self.past_valid | ~self.past_req_valid | self.past_req_ready
            | (p.request.payload.as_value() != self.past_req)))

        self._invariants(m)

    def state_is(self, name):
        return self.regs["state"] == self.regs["encoding"][name]

    def hist_before(self, i):
        """History byte ``i`` as it was a cycle ago (before a byte that came in that cycle)."""
        return Mux(self.past_got, self.h[i + 1], self.h[i])

    def gap_ok_before(self, i):
        """``gap_ok[i]`` as it was a cycle ago."""
        return Mux(self.past_got, self.gap_ok[i + 1], self.gap_ok[i])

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
    """The CRC property: a new request is the last frame received, whole and valid.

    A request is presented the cycle after the parser's CRC check, which is the cycle after
    the frame's last byte; a byte in the check's cycle already belongs to what follows (the
    parser hunts on it), so the request is compared with the checker as it was a cycle ago.
    """
    p = harness.parser
    req = p.request.payload
    known = Cat(*(req.command == int(cmd) for cmd in fmt.REQUEST_LENGTH)).any()
    m.d.comb += Assert(~harness.new | known, "crc: request has a known command")
    for cmd, length in fmt.REQUEST_LENGTH.items():
        c = harness.new & (req.command == int(cmd))
        frame = length + FRAME_OVERHEAD
        m.d.comb += Assert(~c | (req.length == length), f"crc: {cmd.name} length")
        expected = {frame - 1: Const(fmt.SYNC, 8), frame - 2: req.command,
                    frame - 3: Const(length, 8)}
        for j in range(length):
            expected[frame - 4 - j] = req.payload[j]
        for position, value in expected.items():
            m.d.comb += Assert(~c | (harness.hist_before(position) == value),
                               f"crc: {cmd.name} byte {frame - 1 - position} received")
        # The CRC of the bytes after SYNC, their own CRC bytes included, is 0 (the residue of
        # CRC-16/IBM-3740: no final XOR) exactly when the received CRC matches the others.
        m.d.comb += Assert(~c | ((harness.past_frame_bytes == frame - 1)
                                 & (harness.past_frame_crc == 0)),
                           f"crc: {cmd.name} crc ok")
        m.d.comb += Assert(~c | Cat(*(harness.gap_ok_before(i)
                                      for i in range(frame - 1))).all(),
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


def _check_accounting(m, harness):
    """The accounting property (module docstring): a reference framer from the format alone,
    its garbage and frame-end counts, and the parser's counters held against them."""
    h = harness
    p = h.parser
    got, byte = h.got, h.byte
    top = 2 ** 16 - 1
    counters = {name: getattr(p, name) for name in COUNTERS}
    # The equalities are exact while no counter has saturated (module docstring).
    m.d.comb += [Assume(counter != top) for counter in counters.values()]

    ref_open = Signal()
    ref_n = Signal(range(h.max_payload + FRAME_OVERHEAD))   # bytes after SYNC so far
    ref_len = Signal(8)
    garbage = Signal()
    length_end = Signal()
    full_end = Signal()
    timeout_end = Signal()
    m.d.comb += [
        garbage.eq(got & ~ref_open & (byte != fmt.SYNC)),
        length_end.eq(got & ref_open & (ref_n == 1) & (byte > h.max_payload)),
        full_end.eq(got & ref_open & (ref_n >= 2) & (ref_n + 1 == ref_len + 4)),
        timeout_end.eq(ref_open & ~got & (h.since == h.timeout)),
    ]
    with m.If(got):
        with m.If(~ref_open):
            m.d.sync += [ref_open.eq(byte == fmt.SYNC), ref_n.eq(0)]
        with m.Elif(length_end | full_end):
            m.d.sync += ref_open.eq(0)
        with m.Else():
            m.d.sync += ref_n.eq(ref_n + 1)
            with m.If(ref_n == 1):
                m.d.sync += ref_len.eq(byte)
    with m.Elif(timeout_end):
        m.d.sync += ref_open.eq(0)

    # Totals modulo 2**16, as the counters are while they have not saturated.
    ref_garbage = Signal(16)
    ref_frames = Signal(16)
    checking = Signal()      # the cycle after a whole frame's last byte: its CRC check
    delivered = Signal(16)
    m.d.sync += [ref_garbage.eq(ref_garbage + garbage),
                 ref_frames.eq(ref_frames + (length_end | full_end | timeout_end)),
                 checking.eq(full_end),
                 delivered.eq(delivered + (p.request.valid & p.request.ready))]
    frame_counts = sum(counters[name] for name in
                       ("frames_ok", "crc_errors", "length_errors", "unknown_commands",
                        "timeouts"))
    m.d.comb += [
        Assert(counters["garbage_bytes"] == ref_garbage,
               "accounting: every byte outside a frame is counted as garbage"),
        Assert((frame_counts + checking)[:16] == ref_frames,
               "accounting: every frame is counted once (ok or one error counter)"),
        Assert(counters["frames_ok"] == (delivered + counters["overruns"]
                                         + p.request.valid)[:16],
               "accounting: every frame emitted is taken or counted as overrun"),
    ]

    # Invariants: the reference framer is where the parser is.
    r = h.regs
    in_frame = Cat(*(h.state_is(name) for name in
                     ("COMMAND", "LENGTH", "PAYLOAD", "CRC_HI", "CRC_LO"))).any()
    m.d.comb += [
        Assert(ref_open == in_frame, "invariant accounting: reference open in a frame"),
        Assert(checking == h.state_is("CHECK"), "invariant accounting: checking in CHECK"),
        Assert(~h.state_is("COMMAND") | (ref_n == 0), "invariant accounting: COMMAND"),
        Assert(~h.state_is("LENGTH") | (ref_n == 1), "invariant accounting: LENGTH"),
        Assert(~h.state_is("PAYLOAD") | ((ref_n == 2 + r["index"]) & (ref_len == r["length"])),
               "invariant accounting: PAYLOAD"),
        Assert(~h.state_is("CRC_HI") | ((ref_n == 2 + r["length"]) & (ref_len == r["length"])),
               "invariant accounting: CRC_HI"),
        Assert(~h.state_is("CRC_LO") | ((ref_n == 3 + r["length"]) & (ref_len == r["length"])),
               "invariant accounting: CRC_LO"),
    ]


class LinkSpec(Elaboratable):
    """The parser with free inputs, the invariants and one group of properties.

    Parameters
    ----------
    check : str
        ``"crc"``, ``"lockup"``, ``"counters"`` or ``"accounting"`` (module docstring).
    timeout_cycles, max_payload : int
        The parser's parameters (:class:`~hdl.io.link.FrameParser` validates them).
    parser_cls : type
        The parser class; tests pass deliberately broken subclasses to show that the property
        catches them.
    free_counter_init : bool
        Leave the counters' initial values free (as :class:`CounterSaturationCover` does), so
        a bounded check reaches saturation; for ``check="counters"`` only.
    """

    CHECKS = {"crc": _check_request, "lockup": _check_lockup, "counters": _check_counters,
              "accounting": _check_accounting}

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
    bounds are tight); a frame starting in the cycle of the previous frame's CRC check.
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
        # Only a SYNC in the cycle of the CRC check puts the parser in the next frame's
        # COMMAND state as the request appears: frames back to back are parsed.
        m.d.comb += Cover(h.new & h.state_is("COMMAND"),
                          "cover: a SYNC in the cycle of a CRC check starts the next frame")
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
