"""Link fuzz: random and mutated frames into the frame-parser gateware on Verilator, judged by a
reference from the link format (``make fuzz``; a short run is part of ``make test``).

:func:`generate` builds a stimulus from a seed: valid requests, frames with bit flips,
truncated frames, wrong and oversized LENGTH bytes with a good CRC, unknown commands, stray
SYNC bytes, bursts of garbage (some dense with SYNC), frames back to back with no gap, bytes at
the inter-byte timeout's boundary (``timeout - 1`` idle cycles keep a frame, ``timeout`` end
it), and stretches where the consumer holds ``request.ready`` low (overruns). After about a
third of the cases comes a *probe*: a valid frame after more than the timeout of silence, which
a parser that has not locked up always accepts (the host's rule in :mod:`hdl.io.link`).

The stimulus is a list of 32-bit words (:data:`BYTE`, :data:`IDLE`, :data:`READY`,
:data:`RESET`, :data:`SNAPSHOT` in the top 8 bits, the value in the low 24). A native
Verilator loop (:func:`build_fuzz_harness`; the clock runs in C++, Python hands it the whole
stimulus once) plays it into :class:`hdl.io.link.FrameParser` emitted with
``amaranth.back.verilog`` and logs every request taken (cycle, command, payload) and the
counters at each snapshot. :func:`reference` plays the same words through the host's decoder
(:class:`boards.host.protocol.FrameDecoder`, written from :mod:`hdl.io.link_format`) plus the
documented timing: a frame with a gap above ``timeout_cycles`` is a timeout, a request appears
2 cycles after its frame's last byte and is taken in the first cycle with ``ready``, a frame
completed while a request is still not taken is an overrun. The counters saturate at 2**16 - 1,
so the stimulus snapshots and resets the parser every :data:`CHUNK_FRAMES` frames (after
enough silence that everything is counted) and the counts are compared per chunk.

:func:`fuzz` returns, and ``python -m sim.rtl.link_fuzz`` writes to ``fuzz.json``: frames
sent (by kind), acted-on bad frames (requests the reference did not accept), missed valid
frames (accepted by the reference, never taken from the gateware), requests taken in a
different cycle from the reference's, lock-ups (probes not taken 2 cycles after their last
byte), and the counters of both with the dropped-frame totals. A run passes when these counts
are 0 (and the fuzz's own checks: the reference takes every probe, no request is pending at a
reset) and every counter of every chunk matches.

The native loop, not cocotb, because of speed. Measured here (shared 2-core machine) on the
same stimulus, 3,000 frames = 250,605 cycles: cocotb 2.1 on Verilator 5.048 with a coroutine
setting the parser's inputs every cycle ran 9.0 s (28k cycles/s); this loop 0.044 s (5.8M
cycles/s), about 200 times faster. At cocotb's rate 10**5 frames would take 5 minutes of
simulation, here about 2.5 s.
"""

import bisect
import collections
import ctypes
import dataclasses
import hashlib
import json
import pathlib
import random
import sys
import time
from array import array

from amaranth.back import verilog

from boards.host import protocol
from gen import cli
from gen.checks import check_int
from gen.progress import Progress
from hdl.io import COUNTERS, FrameParser
from hdl.io import link_format as fmt
from sim.rtl.cache import REPO, keyed_dir, lock

# The core harness's Verilator helpers (make flags; the version for the cache key).
from sim.rtl.harness import _MAKE_OPT, _verilator_version, verilate_library
from sim.rtl.hdlsim import WAIVERS, setup_toolchain

__all__ = ["BYTE", "IDLE", "READY", "RESET", "SNAPSHOT", "KINDS", "CHUNK_FRAMES",
           "DEFAULT_TIMEOUT_CYCLES", "Stimulus", "Reference", "GatewareRun", "generate",
           "reference", "build_fuzz_harness", "run_gateware", "compare", "fuzz", "main"]

#: Word kinds (top 8 bits); the value is the low 24 bits.
BYTE, IDLE, READY, RESET, SNAPSHOT = range(5)
_VALUE_BITS = 24
_VALUE_MASK = (1 << _VALUE_BITS) - 1

#: Case kinds of the generator and their weights.
KINDS = {
    "valid": 16,
    "bit_flip": 12,
    "truncated": 8,
    "wrong_length": 5,
    "length_too_long": 4,
    "unknown_command": 5,
    "stray_sync": 8,
    "garbage": 8,
    "back_to_back": 8,
    "slow_bytes": 3,
}
#: Frames between two counter snapshots: far below 2**16 - 1 events of any counter (a case
#: sends at most ~45 garbage bytes).
CHUNK_FRAMES = 1000
#: The fuzz's inter-byte timeout. Small, so that gaps at and beyond it cost few cycles: the
#: timeout sets only the width of the parser's idle counter and the constant it is compared
#: with (the formal lock-up proof repeats at the board's value, hdl.formal).
DEFAULT_TIMEOUT_CYCLES = 64
_TOP = "link_parser"


@dataclasses.dataclass
class Stimulus:
    """A generated fuzz stimulus.

    Attributes
    ----------
    words : array.array
        The stimulus words (``"I"``).
    kinds : collections.Counter
        Frames sent, by case kind (``"probe"`` included; a garbage burst counts as one).
    probes : list of int
        Index in ``words`` of each probe frame's last byte.
    timeout_cycles, max_payload : int
        The parser parameters the stimulus was made for.
    """

    words: array
    kinds: collections.Counter
    probes: list
    timeout_cycles: int
    max_payload: int

    @property
    def frames(self):
        return sum(self.kinds.values())


class _Generator:
    def __init__(self, rng, timeout_cycles, max_payload):
        self.rng = rng
        self.timeout = timeout_cycles
        self.max_payload = max_payload
        self.words = array("I")
        self.kinds = collections.Counter()
        self.probes = []
        self.unknown = [c for c in range(256) if c not in set(int(k) for k in fmt.Command)]

    # --- words ------------------------------------------------------------------------------
    def idle(self, cycles):
        while cycles > 0:
            step = min(cycles, _VALUE_MASK)
            self.words.append((IDLE << _VALUE_BITS) | step)
            cycles -= step

    def send(self, data, gaps):
        for byte, gap in zip(data, gaps):
            self.idle(gap)
            self.words.append((BYTE << _VALUE_BITS) | byte)

    def word(self, kind, value=0):
        self.words.append((kind << _VALUE_BITS) | value)

    # --- pieces -----------------------------------------------------------------------------
    def gap(self):
        """Idle cycles before a byte inside a case: mostly none, sometimes at the timeout."""
        r = self.rng.random()
        if r < 0.5:
            return 0                         # the next cycle: back to back
        if r < 0.85:
            return self.rng.randint(1, 3)
        if r < 0.97:
            return self.rng.randint(4, self.timeout - 2)
        # At the boundary: timeout - 1 idle cycles keep the frame, timeout end it.
        return self.rng.choice((self.timeout - 1, self.timeout))

    def gaps(self, n, *, tight=False):
        if tight:
            return [self.rng.randint(0, 2) for _ in range(n)]
        return [self.gap() for _ in range(n)]

    def valid_frame(self):
        command = self.rng.choice(list(fmt.REQUEST_LENGTH))
        n = fmt.REQUEST_LENGTH[command]
        return protocol.encode_frame(command, self.rng.randbytes(n))

    def case(self, kind):
        """Bytes and gaps of one case of ``kind``; the number of frames it holds."""
        rng = self.rng
        if kind == "valid":
            data = self.valid_frame()
            return data, self.gaps(len(data)), 1
        if kind == "bit_flip":
            data = bytearray(self.valid_frame())
            for _ in range(rng.randint(1, 3)):
                data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
            return bytes(data), self.gaps(len(data)), 1
        if kind == "truncated":
            data = self.valid_frame()
            data = data[:rng.randint(1, len(data) - 1)]
            return data, self.gaps(len(data)), 1
        if kind == "wrong_length":
            command = rng.choice(list(fmt.REQUEST_LENGTH))
            n = rng.choice([k for k in range(self.max_payload + 1)
                            if k != fmt.REQUEST_LENGTH[command]])
            data = protocol.encode_frame(command, rng.randbytes(n))
            return data, self.gaps(len(data)), 1
        if kind == "length_too_long":
            command = rng.choice(list(fmt.REQUEST_LENGTH))
            data = protocol.encode_frame(command,
                                         rng.randbytes(rng.randint(self.max_payload + 1, 40)))
            return data, self.gaps(len(data)), 1
        if kind == "unknown_command":
            data = protocol.encode_frame(rng.choice(self.unknown),
                                         rng.randbytes(rng.randint(0, self.max_payload)))
            return data, self.gaps(len(data)), 1
        if kind == "stray_sync":
            data = bytearray(self.valid_frame())
            for _ in range(rng.randint(1, 2)):
                data.insert(rng.randint(0, len(data)), fmt.SYNC)
            return bytes(data), self.gaps(len(data)), 1
        if kind == "garbage":
            n = rng.randint(1, 40)
            sync_share = rng.choice((0.0, 0.02, 0.3))
            data = bytes(fmt.SYNC if rng.random() < sync_share else rng.randrange(256)
                         for _ in range(n))
            return data, self.gaps(n, tight=True), 1
        if kind == "back_to_back":
            frames = [self.valid_frame() for _ in range(rng.randint(2, 4))]
            data = b"".join(frames)
            return data, [0] * len(data), len(frames)
        if kind == "slow_bytes":
            # The longest gap a frame survives before every byte.
            data = self.valid_frame()
            return data, [self.timeout - 1] * len(data), 1
        raise ValueError(f"kind = {kind!r} must be one of {', '.join(KINDS)}")

    def probe(self):
        """More than the timeout of silence, then a valid frame: always accepted."""
        self.idle(self.timeout + self.rng.randint(1, 8))
        data = self.valid_frame()
        self.send(data, self.gaps(len(data), tight=True))
        self.probes.append(len(self.words) - 1)
        self.kinds["probe"] += 1
        # Its request is taken 2 cycles after its last byte: keep the next case (which may
        # stall the consumer) out of those cycles.
        self.idle(2)

    def settle_and_snapshot(self):
        # Silence past the timeout (a partial frame times out) and past the 2 cycles a request
        # takes to appear, with the consumer ready: everything is counted and taken.
        self.word(READY, 1)
        self.idle(self.timeout + 4)
        self.word(SNAPSHOT)


def generate(frames, *, seed=1, timeout_cycles=DEFAULT_TIMEOUT_CYCLES,
             max_payload=fmt.MAX_REQUEST_PAYLOAD):
    """A stimulus of at least ``frames`` frames (see the module docstring).

    Parameters
    ----------
    frames : int
        Frames to send, 1 to 10**7 (a garbage burst counts as one, a back-to-back case as the
        frames it holds, a probe as one).
    seed : int
        Seed of the stimulus.
    timeout_cycles, max_payload : int
        The parameters of the parser the stimulus is for (16 to 2**16, and 6 to 32).
    """
    check_int("frames", frames, 1, 10 ** 7)
    check_int("timeout_cycles", timeout_cycles, 16, 2 ** 16)
    check_int("max_payload", max_payload, max(fmt.REQUEST_LENGTH.values()), 32)
    rng = random.Random(seed)
    g = _Generator(rng, timeout_cycles, max_payload)
    names, weights = list(KINDS), list(KINDS.values())
    g.word(RESET, 2)
    sent = since_snapshot = 0
    while sent < frames:
        kind = rng.choices(names, weights)[0]
        stalled = rng.random() < 0.05
        if stalled:
            g.word(READY, 0)
        data, gaps, n = g.case(kind)
        g.send(data, gaps)
        g.kinds[kind] += n
        sent += n
        since_snapshot += n
        if stalled:
            g.idle(rng.randint(0, 5))
            g.word(READY, 1)
        # Between cases: straight on (the next case may complete a partial frame), a short
        # gap, or a silence past the timeout.
        r = rng.random()
        if r < 0.3:
            pass
        elif r < 0.7:
            g.idle(rng.randint(1, 5))
        else:
            g.idle(timeout_cycles + rng.randint(1, 20))
        if rng.random() < 0.3:
            g.probe()
            sent += 1
            since_snapshot += 1
        if since_snapshot >= CHUNK_FRAMES:
            g.settle_and_snapshot()
            g.word(RESET, 2)
            since_snapshot = 0
    g.settle_and_snapshot()
    return Stimulus(g.words, g.kinds, g.probes, timeout_cycles, max_payload)


@dataclasses.dataclass
class Reference:
    """What the parser must do with a stimulus (:func:`reference`).

    Attributes
    ----------
    taken : list of (int, int, bytes)
        Requests taken from the parser: cycle, command, payload.
    snapshots : list of dict
        The counters (:data:`~hdl.io.link.COUNTERS`) at each snapshot, since the last reset.
    probe_cycles : list of int
        Cycle of each probe frame's last byte.
    lost_at_reset : int
        Requests still pending at a reset (0 by construction of the stimulus).
    cycles : int
        Length of the stimulus in clock cycles.
    """

    taken: list
    snapshots: list
    probe_cycles: list
    lost_at_reset: int
    cycles: int


def reference(stimulus):
    """Play ``stimulus`` through the host decoder with the parser's documented timing."""
    timeout = stimulus.timeout_cycles

    def decoder():
        return protocol.FrameDecoder(max_payload=stimulus.max_payload)

    # Pass 1: the byte stream, the frames it completes and when, ready's timeline.
    cycle = 0
    dec = decoder()
    last = None
    completed = []            # (cycle of the last byte, chunk, frame); chunk i ends at snapshot i
    ready_cycles, ready_levels = [0], [1]
    snapshot_cycles = []
    decoder_counts = []
    probe_set = set(stimulus.probes)
    probe_cycles = []
    for index, word in enumerate(stimulus.words):
        kind, value = word >> _VALUE_BITS, word & _VALUE_MASK
        if kind == BYTE:
            if last is not None and cycle - last > timeout:
                dec.timeout()
            for frame in dec.feed((value,)):
                completed.append((cycle, len(snapshot_cycles), frame))
            if index in probe_set:
                probe_cycles.append(cycle)
            last = cycle
            cycle += 1
        elif kind == IDLE:
            cycle += value
        elif kind == READY:
            if ready_cycles[-1] == cycle:     # the last change in a cycle is the one driven
                ready_levels[-1] = value
            else:
                ready_cycles.append(cycle)
                ready_levels.append(value)
        elif kind == RESET:
            cycle += value
            dec, last = decoder(), None
        elif kind == SNAPSHOT:
            if last is not None and cycle - last > timeout:
                dec.timeout()
            snapshot_cycles.append(cycle)
            decoder_counts.append(dict(dec.counters))

    def next_ready(c):
        """First cycle >= c with ready high (None: never)."""
        i = bisect.bisect_right(ready_cycles, c) - 1
        if ready_levels[i]:
            return c
        for j in range(i + 1, len(ready_cycles)):
            if ready_levels[j]:
                return ready_cycles[j]
        return None

    # Pass 2: the request handshake. A frame whose last byte comes in cycle c is checked in
    # c + 1 and presented from c + 2; a request not taken by its successor's check cycle is
    # an overrun (taken in that very cycle is not: the handshake and the new request coincide).
    taken = []
    overruns = collections.Counter()     # by chunk
    lost = 0
    pending = None                       # (presented from, chunk, frame)

    def settle(pending, before, chunk_end):
        """Take ``pending`` if ready comes by cycle ``before``; True if taken."""
        start, _, frame = pending
        d = next_ready(start)
        if d is not None and d <= before and d < chunk_end:
            taken.append((d, frame.command, frame.payload))
            return True
        return False

    for c, chunk, frame in completed:
        check = c + 1
        if pending is not None:
            if pending[1] != chunk:      # to be taken before its chunk's snapshot and reset
                end = snapshot_cycles[pending[1]]
                lost += not settle(pending, end, end)
            elif not settle(pending, check, float("inf")):
                overruns[chunk] += 1
        pending = (check + 1, chunk, frame)
    if pending is not None:
        end = snapshot_cycles[pending[1]] if pending[1] < len(snapshot_cycles) else cycle
        lost += not settle(pending, end, end)

    snapshots = []
    for chunk, counts in enumerate(decoder_counts):
        snapshots.append({**dict.fromkeys(COUNTERS, 0), **counts, "overruns": overruns[chunk]})
    return Reference(taken, snapshots, probe_cycles, lost, cycle)


# --- the native Verilator loop --------------------------------------------------------------

_CPP = r"""// Generated by sim/rtl/link_fuzz.py: plays fuzz words into the verilated frame parser.
#include <cstdint>
#include <memory>
#include "verilated.h"
#include "V@TOP@.h"

extern "C" {

// Verilator escapes the "__" of Amaranth's port names (rx__valid) as "___05F".
// words[n]: (kind << 24) | value. Logs each request taken as (cycle, payload bits 0..63,
// payload bits 64..79) into requests[3 * cap_requests] and the 7 counters at each snapshot
// into snapshots[7 * cap_snapshots]. counts[0..2] = requests logged, snapshots, cycles.
// Returns 0, or -1 if a log was full.
int64_t fuzz_run(const uint32_t* words, int64_t n, uint64_t* requests, int64_t cap_requests,
                 uint32_t* snapshots, int64_t cap_snapshots, int64_t* counts) {
    auto ctx = std::make_unique<VerilatedContext>();
    auto top = std::make_unique<V@TOP@>(ctx.get(), "dut");
    int64_t n_req = 0, n_snap = 0, status = 0;
    uint64_t cycle = 0;
    int ready = 1;
    top->clk = 0;
    top->rst = 0;
    top->rx___05Fvalid = 0;
    top->rx___05Fpayload = 0;
    top->request___05Fready = ready;
    top->eval();
    auto clock = [&](int valid, int byte, int rst) {
        // The handshake of this cycle, from the registered outputs and the ready we drive.
        if (top->request___05Fvalid && ready) {
            if (n_req < cap_requests) {
                uint64_t* r = requests + 3 * n_req;
                r[0] = cycle;
                r[1] = uint64_t(top->request___05Fpayload[0]) |
                       (uint64_t(top->request___05Fpayload[1]) << 32);
                r[2] = top->request___05Fpayload[2] & 0xFFFF;
                ++n_req;
            } else {
                status = -1;
            }
        }
        top->rx___05Fvalid = valid;
        top->rx___05Fpayload = byte;
        top->request___05Fready = ready;
        top->rst = rst;
        top->clk = 1;
        top->eval();
        top->clk = 0;
        top->eval();
        ++cycle;
    };
    for (int64_t i = 0; i < n; ++i) {
        const uint32_t kind = words[i] >> 24, value = words[i] & 0xFFFFFF;
        switch (kind) {
        case 0: clock(1, int(value), 0); break;
        case 1: for (uint32_t k = 0; k < value; ++k) clock(0, 0, 0); break;
        case 2: ready = value ? 1 : 0; break;
        case 3: for (uint32_t k = 0; k < value; ++k) clock(0, 0, 1); break;
        case 4:
            if (n_snap < cap_snapshots) {
                uint32_t* s = snapshots + 7 * n_snap;
                s[0] = top->frames_ok;
                s[1] = top->crc_errors;
                s[2] = top->length_errors;
                s[3] = top->unknown_commands;
                s[4] = top->timeouts;
                s[5] = top->garbage_bytes;
                s[6] = top->overruns;
                ++n_snap;
            } else {
                status = -1;
            }
            break;
        default: status = -1;
        }
    }
    top->final();
    counts[0] = n_req;
    counts[1] = n_snap;
    counts[2] = int64_t(cycle);
    return status;
}

}  // extern "C"
"""
#: The order of the counters in a snapshot of the C++ loop.
_SNAPSHOT_ORDER = ("frames_ok", "crc_errors", "length_errors", "unknown_commands", "timeouts",
                   "garbage_bytes", "overruns")
assert set(_SNAPSHOT_ORDER) == set(COUNTERS)


def build_fuzz_harness(build_root, *, timeout_cycles=DEFAULT_TIMEOUT_CYCLES,
                       max_payload=fmt.MAX_REQUEST_PAYLOAD, parser_cls=FrameParser, log=print):
    """Emit the parser, verilate it with the fuzz loop into a shared library; return its path.

    Parameters
    ----------
    build_root : path
        Cache directory, anywhere; the build goes to ``build_root/link_fuzz_<content key>/``.
    timeout_cycles, max_payload : int
        The parser's parameters.
    parser_cls : type
        :class:`~hdl.io.link.FrameParser` or a subclass (tests pass a broken one).
    """
    setup_toolchain()
    parser = parser_cls(timeout_cycles=timeout_cycles, max_payload=max_payload)
    text = verilog.convert(parser, name=_TOP, emit_src=False)
    cpp = _CPP.replace("@TOP@", _TOP)
    flags = ["-O3", "--x-assign", "fast", "--x-initial", "fast", "--noassert"]
    cflags = "-fPIC -std=c++17 -march=native"
    out_dir = keyed_dir(pathlib.Path(build_root).resolve(), "link_fuzz", generator=False,
                        verilog=hashlib.sha256(text.encode()).hexdigest(), cpp=cpp, flags=flags,
                        cflags=cflags, make=_MAKE_OPT, waivers=WAIVERS.read_text(),
                        verilator=_verilator_version())
    lib = out_dir / "liblink_fuzz.so"
    with lock(out_dir):
        if lib.exists():
            return lib
        verilog_path = out_dir / f"{_TOP}.v"
        verilog_path.write_text(text)
        cpp_path = out_dir / "link_fuzz.cpp"
        cpp_path.write_text(cpp)
        verilate_library(out_dir=out_dir, top=_TOP, sources=[verilog_path, cpp_path],
                         flags=flags, cflags=cflags, lib=lib, log=log, what="link fuzz loop")
    return lib


@dataclasses.dataclass
class GatewareRun:
    """What the verilated parser did: requests taken (cycle, command, payload), counters at
    each snapshot, cycles run, wall seconds of the C++ loop."""

    taken: list
    snapshots: list
    cycles: int
    seconds: float


def run_gateware(lib_path, stimulus):
    """Play ``stimulus`` into the library from :func:`build_fuzz_harness`."""
    lib = ctypes.CDLL(str(lib_path))
    lib.fuzz_run.restype = ctypes.c_int64
    lib.fuzz_run.argtypes = [ctypes.c_void_p, ctypes.c_int64, ctypes.c_void_p, ctypes.c_int64,
                             ctypes.c_void_p, ctypes.c_int64, ctypes.c_void_p]
    words = stimulus.words
    n_bytes = sum(1 for w in words if w >> _VALUE_BITS == BYTE)
    n_snaps = sum(1 for w in words if w >> _VALUE_BITS == SNAPSHOT)
    cap_requests = n_bytes // 5 + 16     # a frame has at least 5 bytes
    requests = (ctypes.c_uint64 * (3 * cap_requests))()
    snapshots = (ctypes.c_uint32 * (7 * max(n_snaps, 1)))()
    counts = (ctypes.c_int64 * 3)()
    buffer = (ctypes.c_uint32 * len(words)).from_buffer(words)
    started = time.perf_counter()
    status = lib.fuzz_run(buffer, len(words), requests, cap_requests, snapshots, n_snaps,
                          counts)
    seconds = time.perf_counter() - started
    del buffer      # release the export of ``words``
    if status != 0:
        raise RuntimeError(f"the fuzz loop returned {status} (a log overflowed or a bad word)")
    taken = []
    for i in range(counts[0]):
        cycle, lo, hi = requests[3 * i:3 * i + 3]
        bits = lo | (hi << 64)
        command, length = bits & 0xFF, (bits >> 8) & 0xFF
        payload = bytes((bits >> (16 + 8 * j)) & 0xFF for j in range(min(length,
                                                                          stimulus.max_payload)))
        taken.append((cycle, command, payload))
    snaps = [dict(zip(_SNAPSHOT_ORDER, snapshots[7 * i:7 * i + 7])) for i in range(counts[1])]
    return GatewareRun(taken, snaps, counts[2], seconds)


def compare(stimulus, ref, gate):
    """The fuzz's verdict: counts of every kind of disagreement (all 0 for a pass) and totals."""
    ref_set = collections.Counter((c, p) for _, c, p in ref.taken)
    gate_set = collections.Counter((c, p) for _, c, p in gate.taken)
    acted_on_bad = sum((gate_set - ref_set).values())
    missed = sum((ref_set - gate_set).values())
    ref_timed = collections.Counter(ref.taken)
    gate_timed = collections.Counter(gate.taken)
    off_time = sum((gate_timed - ref_timed).values()) - acted_on_bad
    taken_cycles = collections.defaultdict(list)
    for cycle, command, payload in gate.taken:
        taken_cycles[cycle].append((command, payload))
    # A probe is taken 2 cycles after its last byte (the consumer is ready at every probe).
    lockups = sum(1 for c in ref.probe_cycles if not taken_cycles.get(c + 2))
    ref_cycles = {cycle for cycle, _, _ in ref.taken}
    probes_refused_by_reference = sum(1 for c in ref.probe_cycles if c + 2 not in ref_cycles)
    mismatches = []
    if len(ref.snapshots) != len(gate.snapshots):
        mismatches.append(f"{len(gate.snapshots)} snapshots, the reference has "
                          f"{len(ref.snapshots)}")
    for i, (r, g) in enumerate(zip(ref.snapshots, gate.snapshots)):
        for name in COUNTERS:
            if r[name] != g[name]:
                mismatches.append(f"chunk {i} {name}: gateware {g[name]}, reference {r[name]}")
    totals_ref = {name: sum(s[name] for s in ref.snapshots) for name in COUNTERS}
    totals_gate = {name: sum(s[name] for s in gate.snapshots) for name in COUNTERS}
    dropped = ("crc_errors", "length_errors", "unknown_commands", "timeouts", "overruns")
    return {
        "frames": stimulus.frames,
        "frames_by_kind": dict(sorted(stimulus.kinds.items())),
        "bytes": sum(1 for w in stimulus.words if w >> _VALUE_BITS == BYTE),
        "cycles": gate.cycles,
        "requests_taken": len(gate.taken),
        "requests_reference": len(ref.taken),
        "acted_on_bad_frames": acted_on_bad,
        "missed_valid_frames": missed,
        "requests_off_time": off_time,
        "probes": len(ref.probe_cycles),
        "lockups": lockups,
        "probes_refused_by_reference": probes_refused_by_reference,
        "lost_at_reset": ref.lost_at_reset,
        "counters_gateware": totals_gate,
        "counters_reference": totals_ref,
        "dropped_frames_reference": sum(totals_ref[n] for n in dropped),
        "dropped_frames_counted": sum(totals_gate[n] for n in dropped),
        "counter_mismatches": len(mismatches),
        "first_mismatches": mismatches[:10],
        "passed": (acted_on_bad == missed == off_time == lockups == ref.lost_at_reset
                   == probes_refused_by_reference == 0 and not mismatches),
    }


#: The steps of :func:`fuzz`, for its progress.
FUZZ_STEPS = ("build", "generate", "verilator", "reference", "compare")


def fuzz(frames, *, seed=1, build_root, timeout_cycles=DEFAULT_TIMEOUT_CYCLES,
         max_payload=fmt.MAX_REQUEST_PAYLOAD, parser_cls=FrameParser, log=print,
         progress=None):
    """Generate, run on Verilator, run the reference, compare; return :func:`compare`'s dict
    with the wall seconds of each step (``seconds``). ``progress``
    (:class:`gen.progress.Progress`-like, optional) is told of each of :data:`FUZZ_STEPS`."""
    step = progress.update if progress is not None else (lambda: None)
    t0 = time.perf_counter()
    lib = build_fuzz_harness(build_root, timeout_cycles=timeout_cycles,
                             max_payload=max_payload, parser_cls=parser_cls, log=log)
    step()
    t1 = time.perf_counter()
    stimulus = generate(frames, seed=seed, timeout_cycles=timeout_cycles,
                        max_payload=max_payload)
    step()
    t2 = time.perf_counter()
    gate = run_gateware(lib, stimulus)
    step()
    t3 = time.perf_counter()
    ref = reference(stimulus)
    step()
    t4 = time.perf_counter()
    result = compare(stimulus, ref, gate)
    step()
    result.update(seed=seed, timeout_cycles=timeout_cycles, max_payload=max_payload,
                  gateware_cycles_per_s=round(gate.cycles / gate.seconds),
                  seconds={"build": round(t1 - t0, 2), "generate": round(t2 - t1, 2),
                           "verilator": round(gate.seconds, 2), "reference": round(t4 - t3, 2),
                           "total": round(time.perf_counter() - t0, 2)})
    return result


def build_parser():
    parser = cli.Parser(prog="python -m sim.rtl.link_fuzz", description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=cli.int_range(1, 10**7, note="generate()'s range"),
                        default=100_000, help="frames to send")
    parser.add_argument("--seed", type=cli.int_range(0, 2**63 - 1), default=1,
                        help="seed of the stimulus")
    parser.add_argument("--timeout-cycles", type=cli.int_range(16, 2**16, note=(
        "generate()'s range")), default=DEFAULT_TIMEOUT_CYCLES,
                        help="the parser's inter-byte timeout")
    parser.add_argument("--out", default="build/reports", type=cli.output_dir(),
                        help="where fuzz.json goes")
    parser.add_argument("--build", default=str(REPO / "build" / "fuzz"), type=cli.output_dir(),
                        help="build cache of the verilated parser")
    return parser


def main(argv=None):
    return cli.run(build_parser(), _main, argv, with_provenance=True)


def _main(args, prov):
    with Progress("link fuzz", len(FUZZ_STEPS), unit="step", heartbeat=True,
                  interval_s=10.0) as bar:
        result = fuzz(args.frames, seed=args.seed, build_root=args.build,
                      timeout_cycles=args.timeout_cycles, log=bar.write, progress=bar)
    result["provenance"] = prov
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "fuzz.json"
    path.write_text(json.dumps(result, indent=2) + "\n")
    print(f"{'PASS' if result['passed'] else 'FAIL'} link fuzz: {result['frames']} frames, "
          f"{result['bytes']} bytes, {result['cycles']} cycles; acted-on bad frames "
          f"{result['acted_on_bad_frames']}, missed valid {result['missed_valid_frames']}, "
          f"off time {result['requests_off_time']}, lock-ups {result['lockups']} of "
          f"{result['probes']} probes; dropped {result['dropped_frames_reference']} "
          f"(reference) / {result['dropped_frames_counted']} (counted), counter mismatches "
          f"{result['counter_mismatches']}; {result['seconds']['total']} s")
    for line in result["first_mismatches"]:
        print("  " + line)
    print(f"wrote {path}")
    return 0 if result["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
