"""Link fuzz (sim.rtl.link_fuzz): the short run of ``make test``, the fuzz catching the parser
before the fix of issue 11, the reference's timing rules on hand-built stimuli (expected
values from their construction) and the verdict counting each kind of disagreement."""

import collections
from array import array

import pytest

from boards.host import protocol
from hdl.io import link_format as fmt
from hdl.io.link import COUNTERS
from sim.rtl import link_fuzz as lf
from tests.helpers.link_mutants import DropInCheckParser

#: The short run: a few thousand frames, about a second once the loop is built.
SHORT_FRAMES = 3000


def test_short_fuzz_on_verilator(build_root):
    result = lf.fuzz(SHORT_FRAMES, seed=11, build_root=build_root, log=lambda *_: None)
    assert result["passed"], result["first_mismatches"]
    for key in ("acted_on_bad_frames", "missed_valid_frames", "requests_off_time", "lockups",
                "probes_refused_by_reference", "lost_at_reset", "counter_mismatches"):
        assert result[key] == 0, key
    assert result["counters_gateware"] == result["counters_reference"]
    assert result["dropped_frames_counted"] == result["dropped_frames_reference"]
    assert result["frames"] >= SHORT_FRAMES
    # Not vacuous: every kind sent, every counter counting, probes and requests taken.
    assert set(lf.KINDS) | {"probe"} == set(result["frames_by_kind"])
    assert all(result["counters_reference"][name] > 0 for name in COUNTERS), \
        result["counters_reference"]
    assert result["probes"] > 0 and result["requests_taken"] > 0


@pytest.mark.slow
def test_fuzz_catches_a_parser_that_drops_a_byte_after_a_frame(build_root):
    # Another Verilator build (about 15 s, cached in build/tests).
    result = lf.fuzz(SHORT_FRAMES, seed=11, build_root=build_root,
                     parser_cls=DropInCheckParser, log=lambda *_: None)
    assert not result["passed"]
    assert result["missed_valid_frames"] > 0
    assert result["counter_mismatches"] > 0


# --- the reference on hand-built stimuli ---------------------------------------------------

T = 20   # timeout_cycles of the hand-built stimuli


class Words:
    """Build a stimulus word by word, keeping the cycle count."""

    def __init__(self):
        self.words = array("I")
        self.cycle = 0
        self.put(lf.RESET, 2)

    def put(self, kind, value=0):
        self.words.append((kind << 24) | value)
        if kind in (lf.IDLE, lf.RESET):
            self.cycle += value
        elif kind == lf.BYTE:
            self.cycle += 1

    def send(self, data, gap=0):
        """Bytes of ``data``, ``gap`` idle cycles before each; the cycle of the last one."""
        for byte in data:
            if gap:
                self.put(lf.IDLE, gap)
            self.put(lf.BYTE, byte)
        return self.cycle - 1

    def stimulus(self):
        self.put(lf.READY, 1)
        self.put(lf.IDLE, T + 4)
        self.put(lf.SNAPSHOT)
        return lf.Stimulus(self.words, collections.Counter(), [], T, fmt.MAX_REQUEST_PAYLOAD)


def judged(stimulus, lib):
    """The reference's verdict on ``stimulus`` and the gateware's, which must agree."""
    ref = lf.reference(stimulus)
    gate = lf.run_gateware(lib, stimulus)
    verdict = lf.compare(stimulus, ref, gate)
    assert verdict["passed"], verdict["first_mismatches"]
    return ref


@pytest.fixture(scope="module")
def lib(build_root):
    return lf.build_fuzz_harness(build_root, timeout_cycles=T, log=lambda *_: None)


def test_reference_gap_at_the_timeout_keeps_the_frame(lib):
    w = Words()
    last = w.send(protocol.start(), gap=T - 1)
    ref = judged(w.stimulus(), lib)
    assert ref.taken == [(last + 2, fmt.Command.START, b"")]
    assert ref.snapshots[0]["frames_ok"] == 1 and ref.snapshots[0]["timeouts"] == 0


def test_reference_gap_past_the_timeout_ends_the_frame(lib):
    w = Words()
    frame = protocol.read_status()
    w.send(frame[:2])
    w.send(frame[2:], gap=T)            # T idle cycles: the parser times out in the last one
    ref = judged(w.stimulus(), lib)
    assert ref.taken == []
    counts = ref.snapshots[0]
    assert counts["timeouts"] == 1 and counts["frames_ok"] == 0
    assert counts["garbage_bytes"] == sum(b != fmt.SYNC for b in frame[2:])


def test_reference_back_to_back_frames_and_an_overrun(lib):
    w = Words()
    w.put(lf.READY, 0)
    w.send(protocol.start())
    w.send(protocol.read_status())       # in the cycle after START's check: no gap at all
    w.put(lf.IDLE, 5)
    released = w.cycle
    w.put(lf.READY, 1)
    ref = judged(w.stimulus(), lib)
    # START was never taken: READ_STATUS replaced it (an overrun) and is taken on release.
    assert ref.taken == [(released, fmt.Command.READ_STATUS, b"")]
    assert ref.snapshots[0]["overruns"] == 1 and ref.snapshots[0]["frames_ok"] == 2


# --- the verdict ---------------------------------------------------------------------------

def test_compare_counts_each_disagreement():
    stimulus = lf.generate(400, seed=3)
    ref = lf.reference(stimulus)

    def verdict(taken=None, snapshots=None):
        gate = lf.GatewareRun(list(ref.taken) if taken is None else taken,
                              [dict(s) for s in ref.snapshots] if snapshots is None
                              else snapshots, ref.cycles, 1.0)
        return lf.compare(stimulus, ref, gate)

    assert verdict()["passed"]
    extra = verdict(taken=ref.taken + [(ref.cycles, fmt.Command.START, b"")])
    assert extra["acted_on_bad_frames"] == 1 and not extra["passed"]
    probe_take = next(t for t in ref.taken if t[0] - 2 in set(ref.probe_cycles))
    missing = verdict(taken=[t for t in ref.taken if t != probe_take])
    assert missing["missed_valid_frames"] == 1 and missing["lockups"] == 1
    first = ref.taken[0]
    late = verdict(taken=[(first[0] + 1, *first[1:])] + ref.taken[1:])
    assert late["requests_off_time"] == 1 and late["acted_on_bad_frames"] == 0
    snaps = [dict(s) for s in ref.snapshots]
    snaps[0]["crc_errors"] += 1
    counted = verdict(snapshots=snaps)
    assert counted["counter_mismatches"] == 1
    assert counted["dropped_frames_counted"] == counted["dropped_frames_reference"] + 1


def test_generate_is_seeded_and_checks_its_parameters():
    a, b = lf.generate(200, seed=5), lf.generate(200, seed=5)
    assert a.words == b.words and a.frames >= 200
    assert lf.generate(200, seed=6).words != a.words
    with pytest.raises(ValueError, match=r"frames = 0 is out of range: allowed 1 <= frames"):
        lf.generate(0)
    with pytest.raises(ValueError, match=r"timeout_cycles = 8 is out of range: allowed "
                                         r"16 <= timeout_cycles <= 65536"):
        lf.generate(10, timeout_cycles=8)
