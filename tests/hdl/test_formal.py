"""Formal checks (hdl.formal and the specs beside the link and the watchdog).

Runs every registry entry marked ``quick`` (each a few seconds; ``make formal`` runs them all),
shows on deliberately broken blocks, built here, that the properties fail where they must
(the proofs are not vacuous), and tests the driver's log reading on canned SymbiYosys output.
"""

import json
import random
import threading
import time
from unittest import mock

import pytest
from amaranth import Elaboratable, Module, Signal
from amaranth.sim import Simulator

from hdl import formal
from hdl._validating import silence_unused
from hdl.io import link_format
from hdl.io.link import COUNTERS, FrameParser
from hdl.io.link_formal import (
    BOARD_TIMEOUT_CYCLES,
    CRC_INIT,
    LinkSpec,
    crc16,
    crc16_value,
    parser_internals,
)
from hdl.io.watchdog import Watchdog
from hdl.io.watchdog_formal import WatchdogSpec
from tests.helpers.formal_mutants import assert_counterexample, run_like
from tests.helpers.link_mutants import DropInCheckParser

QUICK = [pytest.param(check, marks=pytest.mark.slow) if check.slow else check
         for check in formal.CHECKS if check.quick]


@pytest.mark.parametrize("check", QUICK, ids=[check.name for check in formal.CHECKS
                                              if check.quick])
def test_property_holds(check, tmp_path):
    result = formal.run_check(check, work_dir=tmp_path)
    assert result.status == "PASS", f"{result.detail} (log {result.log_path})"
    assert result.line().startswith(f"PASS {check.name} {check.mode} depth={check.depth} ")


# --- deliberately broken blocks: the properties must catch them -------------------------------

class _StuckMatch(Elaboratable):
    """A CRC processor whose ``match_detected`` is stuck at 1."""

    def __init__(self, parameters):
        self._real = parameters.create()
        self.start, self.data, self.valid = self._real.start, self._real.data, self._real.valid
        self.crc = self._real.crc
        self.match_detected = Signal()

    def elaborate(self, platform):
        m = Module()
        m.submodules.real = self._real
        m.d.comb += self.match_detected.eq(1)
        return m


class _StuckMatchParameters:
    def __init__(self, parameters):
        self._parameters = parameters

    def create(self):
        return _StuckMatch(self._parameters)


class CrcBlindParser(FrameParser):
    """A parser that skips the CRC comparison: every frame's CRC "matches"."""

    def elaborate(self, platform):
        # FrameParser builds its CRC unit from link_format.CRC_PARAMETERS in elaborate().
        stuck = _StuckMatchParameters(link_format.CRC_PARAMETERS)
        with mock.patch.object(link_format, "CRC_PARAMETERS", stuck):
            return super().elaborate(platform)


class CrcBlindAt32Parser(CrcBlindParser):
    """A parser that skips the CRC comparison only when built with the largest buffer (32
    bytes): the board's proof cannot see it, ``link_crc_max_payload_32`` must."""

    def elaborate(self, platform):
        if self.max_payload == 32:
            return super().elaborate(platform)
        return FrameParser.elaborate(self, platform)


class NeverTimesOutParser(FrameParser):
    """A parser whose inter-byte timeout never fires: a frame cut short holds it forever."""

    def elaborate(self, platform):
        m = super().elaborate(platform)
        driven = {sig.name: sig for sig in m._driving.keys()}
        # a later assignment in the same domain takes priority over the comparison
        m.d.comb += driven["timed_out"].eq(0)
        return m


class WrappingParser(FrameParser):
    """Counters that wrap from 2**16 - 1 to 0."""

    def elaborate(self, platform):
        m = super().elaborate(platform)
        for name in COUNTERS:
            counter = getattr(self, name)
            # A later assignment in the same domain takes priority over the saturating one.
            with m.If(counter == 2 ** 16 - 1):
                m.d.sync += counter.eq(0)
        return m


class ForgetfulWatchdog(Watchdog):
    """A watchdog that holds a fault for one cycle only: it forgets to latch."""

    def elaborate(self, platform):
        m = super().elaborate(platform)
        with m.If(self.faults != 0):
            m.d.sync += self.faults.eq(0)
        return m


class NarrowCompareWatchdog(Watchdog):
    """A range check on the low 16 bits of each sample only: right at the board's 16-bit
    samples, a false alarm (or a missed fault) with wider ones."""

    def elaborate(self, platform):
        m = super().elaborate(platform)
        bad = {sig.name: sig for sig in m._driving.keys()}["bad"]
        for i in range(self.channels):
            low = self.samples[i][:16]
            m.d.comb += bad[i].eq(self.sample_valid[i]
                                  & ((low < self.min_counts) | (low > self.max_counts)))
        return m


class ClearFirstWatchdog(Watchdog):
    """The watchdog before the fix of issue 11: ``clear`` wins over a new fault, so a bad
    sample in the cycle of a clear is never latched."""

    def elaborate(self, platform):
        m = super().elaborate(platform)
        with m.If(self.clear):
            m.d.sync += self.faults.eq(0)
        return m


def test_crc_property_catches_a_parser_that_skips_the_crc(tmp_path):
    # The shortest frame (no payload), one byte a cycle: bytes at steps 0-4, CHECK at 5, the
    # request at 6.
    result = formal.run(LinkSpec(check="crc", parser_cls=CrcBlindParser), name="crc_blind",
                        mode="bmc", depth=12, work_dir=tmp_path)
    assert result.status == "FAIL", result.detail
    assert any(name.startswith("crc: ") and name.endswith(" crc ok") for name in result.failed)
    assert not any(name.startswith("invariant") for name in result.failed), result.failed


def test_accounting_property_catches_a_parser_that_drops_a_byte_after_a_frame(tmp_path):
    # DropInCheckParser (tests/helpers/link_mutants.py) is the parser before the fix.
    # START (5 bytes) in consecutive cycles ends at step 4; the byte in CHECK comes at step 5.
    result = formal.run(LinkSpec(check="accounting", parser_cls=DropInCheckParser),
                        name="drop_in_check", mode="bmc", depth=8, work_dir=tmp_path)
    assert result.status == "FAIL", result.detail
    assert "accounting: every byte outside a frame is counted as garbage" in result.failed
    assert not any(name.startswith("invariant") for name in result.failed), result.failed


def test_counter_property_catches_a_wrapping_counter(tmp_path):
    spec = LinkSpec(check="counters", parser_cls=WrappingParser, free_counter_init=True)
    result = formal.run(spec, name="wrapping", mode="bmc", depth=3, work_dir=tmp_path)
    assert result.status == "FAIL", result.detail
    assert any(name.startswith("counters: ") and "never decreases" in name
               for name in result.failed), result.failed


def test_latch_property_catches_a_watchdog_that_forgets(tmp_path):
    result = formal.run(WatchdogSpec(watchdog_cls=ForgetfulWatchdog), name="forgetful",
                        mode="bmc", depth=4, work_dir=tmp_path)
    assert result.status == "FAIL", result.detail
    assert "latched: no fault bit falls without clear" in result.failed


def test_clear_property_catches_a_clear_that_wins_over_a_new_fault(tmp_path):
    result = formal.run(WatchdogSpec(watchdog_cls=ClearFirstWatchdog), name="clear_first",
                        mode="bmc", depth=3, work_dir=tmp_path)
    assert result.status == "FAIL", result.detail
    assert "reaction: expected fault bits set 1 cycle after the condition" in result.failed
    assert "clear: faults are exactly the range conditions of the clear's cycle" in result.failed
    assert not any(name.startswith("invariant") for name in result.failed), result.failed


# --- the checker's own CRC -----------------------------------------------------------------

def test_crc16_reference_is_the_link_format_crc():
    rng = random.Random(11)
    for n in range(40):
        data = bytes(rng.randrange(256) for _ in range(n))
        assert crc16(data) == link_format.CRC_PARAMETERS.compute(data)
    assert crc16(b"123456789") == 0x29B1  # CRC-16/IBM-3740's catalogue check value


def test_crc16_value_in_gateware_equals_the_reference():
    inputs = [Signal(8, name=f"in{i}") for i in range(10)]
    start = Signal(16)
    whole = {n: Signal(16, name=f"crc{n}") for n in range(len(inputs) + 1)}
    resumed = Signal(16)
    m = Module()
    m.d.comb += [whole[n].eq(crc16_value(inputs[:n])) for n in whole]
    m.d.comb += resumed.eq(crc16_value(inputs[3:], start))   # from a CRC so far
    rng = random.Random(5)

    async def testbench(ctx):
        for _ in range(25):
            data = bytes(rng.randrange(256) for _ in inputs)
            for sig, byte in zip(inputs, data):
                ctx.set(sig, byte)
            ctx.set(start, crc16(data[:3]))
            for n, sig in whole.items():
                assert ctx.get(sig) == crc16(data[:n])
            assert ctx.get(resumed) == crc16(data)
        assert crc16(b"") == CRC_INIT

    sim = Simulator(m)
    sim.add_testbench(testbench)
    sim.run()


# --- the driver ----------------------------------------------------------------------------

IL = r"""attribute \top 1
module \top
end
module \top.spec
  attribute \src "/x/link_formal.py:300"
  cell $check $12
    parameter \FORMAT "crc: START crc ok"
    parameter \FLAVOR "assert"
  end
  attribute \src "/x/link_formal.py:300"
  cell $check $15
    parameter \FORMAT "crc: READ_LOG crc ok"
    parameter \FLAVOR "assert"
  end
  attribute \src "/x/link_formal.py:310"
  cell $check $20
    parameter \FORMAT "cover: START request"
    parameter \FLAVOR "cover"
  end
end
"""

PASS_LOG = """\
SBY 14:19:54 [toy] engine_0.induction: ##   0:00:00  Temporal induction successful.
SBY 14:19:54 [toy] summary: engine_0 (smtbmc yices) returned pass for basecase
SBY 14:19:54 [toy] summary: engine_0 (smtbmc yices) returned pass for induction
SBY 14:19:54 [toy] summary: successful proof by k-induction.
SBY 14:19:54 [toy] DONE (PASS, rc=0)
"""

FAIL_LOG = """\
SBY 14:20:18 [toy] engine_0: ##   0:00:00  Assert failed in top.spec: /x/link_formal.py:300 \
(_witness_.check_15)
SBY 14:20:18 [toy] summary: engine_0 (smtbmc yices) returned FAIL
SBY 14:20:18 [toy] summary: counterexample trace: toy/engine_0/trace.vcd
SBY 14:20:18 [toy] summary:   failed assertion top.spec._witness_.check_15 at \
/x/link_formal.py:300 step 9
SBY 14:20:18 [toy] DONE (FAIL, rc=2)
"""

UNKNOWN_LOG = """\
SBY 14:22:09 [t] summary: engine_0 (smtbmc yices) returned pass for basecase
SBY 14:22:09 [t] summary: engine_0 (smtbmc yices) returned FAIL for induction
SBY 14:22:09 [t] summary: counterexample trace [induction]: t/engine_0/trace_induct.vcd
SBY 14:22:09 [t] summary:   failed assertion top.spec._witness_.check_12 at /x/link_formal.py:300
SBY 14:22:09 [t] DONE (UNKNOWN, rc=4)
"""

BASECASE_LOG = """\
SBY 14:23:01 [t] summary: engine_0 (smtbmc yices) returned FAIL for basecase
SBY 14:23:01 [t] summary: counterexample trace [basecase]: t/engine_0/trace.vcd
SBY 14:23:01 [t] summary:   failed assertion top.spec._witness_.check_15 at /x/link_formal.py:300 \
step 1
SBY 14:23:01 [t] summary: counterexample trace [induction]: t/engine_0/trace_induct.vcd
SBY 14:23:01 [t] summary:   failed assertion top.spec._witness_.check_12 at /x/link_formal.py:300
SBY 14:23:01 [t] DONE (FAIL, rc=2)
"""

COVER_LOG = """\
SBY 14:22:10 [t] summary: engine_0 (smtbmc yices) returned FAIL
SBY 14:22:10 [t] summary: cover trace: t/engine_0/trace0.vcd
SBY 14:22:10 [t] summary:   reached cover statement top.spec._witness_.check_99 at /x/a.py:1 step 2
SBY 14:22:10 [t] summary: unreached cover statements:
SBY 14:22:10 [t] summary:   top.spec._witness_.check_20 at /x/link_formal.py:310
SBY 14:22:10 [t] DONE (FAIL, rc=2)
"""


def test_property_messages_by_witness_and_by_line():
    messages = formal.property_messages(IL)
    assert messages["top.spec._witness_.check_15"] == ["crc: READ_LOG crc ok"]
    assert messages["/x/link_formal.py:300"] == ["crc: START crc ok", "crc: READ_LOG crc ok"]
    assert messages["top.spec._witness_.check_20"] == ["cover: START request"]


@pytest.mark.parametrize("log, status, failed, detail", [
    (PASS_LOG, "PASS", (), "successful proof by k-induction."),
    (FAIL_LOG, "FAIL", ("crc: READ_LOG crc ok",), "counterexample: crc: READ_LOG crc ok"),
    (UNKNOWN_LOG, "UNKNOWN", ("crc: START crc ok",),
     "not proved: the induction step fails for crc: START crc ok"),
    (BASECASE_LOG, "FAIL", ("crc: READ_LOG crc ok",), "counterexample: crc: READ_LOG crc ok"),
    (COVER_LOG, "FAIL", ("cover: START request",), "unreached cover: cover: START request"),
    ("SBY 1:00:00 [t] ERROR: Missing section [engines]\n", "ERROR", (),
     "SBY 1:00:00 [t] ERROR: Missing section [engines]"),
    ("SBY 1:00:00 [t] DONE (TIMEOUT, rc=8)\n", "ERROR", (), "SymbiYosys status TIMEOUT"),
])
def test_parse_log(log, status, failed, detail):
    assert formal.parse_log(log, formal.property_messages(IL)) == (status, failed, detail)


def test_parse_log_without_messages_names_witness_and_line():
    _, failed, _ = formal.parse_log(FAIL_LOG)
    assert failed == ("top.spec._witness_.check_15 at /x/link_formal.py:300",)


def test_run_reports_a_missing_tool_as_error(tmp_path, monkeypatch):
    monkeypatch.setattr(formal, "_tool", lambda name: None if name == formal.SBY else name)
    result = formal.run(WatchdogSpec(), name="no_tool", mode="prove", depth=2,
                        work_dir=tmp_path)
    assert result.status == "ERROR"
    assert result.detail.startswith(f"not found: {formal.SBY}")
    assert result.log_path.read_text().startswith("not found")


@pytest.mark.parametrize("kwargs, error, match", [
    ({"name": "a/b"}, ValueError, r"name = 'a/b' must be letters, digits and '_'"),
    ({"mode": "sim"}, ValueError, r"mode = 'sim' must be one of 'prove', 'bmc', 'cover'"),
    ({"depth": 0}, ValueError, r"depth = 0 is out of range: allowed 1 <= depth <= 10000"),
    ({"depth": 2.0}, TypeError, r"depth must be an integer, not 2.0"),
    ({"timeout_s": 0}, ValueError, r"timeout_s = 0 is out of range: allowed 1 <= timeout_s"),
    ({"solver": "minisat"}, ValueError, r"solver = 'minisat' must be one of 'yices', 'z3'"),
])
def test_run_rejects_bad_parameters(kwargs, error, match, tmp_path):
    args = {"name": "x", "mode": "prove", "depth": 2, **kwargs}
    spec = WatchdogSpec()
    with pytest.raises(error, match=match):
        formal.run(spec, work_dir=tmp_path, **args)
    silence_unused(spec, spec.dut)   # rejected before elaboration, as intended


def test_spec_rejects_bad_parameters():
    with pytest.raises(ValueError, match=r"check = 'speed' must be one of 'crc', 'lockup'"):
        LinkSpec(check="speed")
    with pytest.raises(ValueError, match=r"free_counter_init = True is only for "
                                         r"check='counters', not check='crc'"):
        LinkSpec(check="crc", free_counter_init=True)


def test_reports_table_and_json(tmp_path):
    results = [formal.FormalResult("link_crc", "prove", 2, "PASS", 6.04, tmp_path / "a.log"),
               formal.FormalResult("watchdog", "prove", 2, "FAIL", 2.5, tmp_path / "b.log",
                                   ("latched: no fault bit falls without clear",),
                                   "counterexample: latched: no fault bit falls without clear")]
    md_path, json_path = formal.write_reports(results, tmp_path / "reports")
    md = md_path.read_text()
    assert "| `link_crc` | prove | 2 | PASS | 6.0 | every request the parser presents" in md
    assert "| `watchdog` | prove | 2 | FAIL | 2.5 | **counterexample: latched:" in md
    assert "1 of 2 passed." in md
    data = json.loads(json_path.read_text())
    assert data["solver"] == formal.SOLVER
    assert data["results"][1]["failed"] == ["latched: no fault bit falls without clear"]
    assert data["results"][0]["seconds"] == 6.04


def test_registry_names_unique_modes_valid():
    names = [check.name for check in formal.CHECKS]
    assert len(names) == len(set(names))
    assert all(check.mode in formal.MODES and check.depth >= 1 for check in formal.CHECKS)
    assert {"link_crc", "link_lockup", "link_counters", "watchdog"} <= set(names)


def test_main_lists_and_rejects_unknown_names(capsys):
    assert formal.main(["--list"]) == 0
    listed = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in listed] == [check.name for check in formal.CHECKS]
    with pytest.raises(SystemExit) as exit_info:
        formal.main(["--only", "nonsense"])
    assert exit_info.value.code == 2
    assert "--only: only = 'nonsense' must be one of 'link_crc'" in capsys.readouterr().err


def test_main_prints_a_line_per_check_writes_reports_and_fails_on_any_failure(
        tmp_path, monkeypatch, capsys):
    statuses = {"link_crc": "PASS", "watchdog": "FAIL"}

    def fake_run_check(check, **_):
        return formal.FormalResult(check.name, check.mode, check.depth, statuses[check.name],
                                   1.5, tmp_path / f"{check.name}.log", (), "canned")

    monkeypatch.setattr(formal, "run_check", fake_run_check)
    depth = {check.name: check.depth for check in formal.CHECKS}
    out = tmp_path / "reports"
    assert formal.main(["--only", "link_crc", "--out", str(out)]) == 0
    assert capsys.readouterr().out.splitlines()[0] == (
        f"PASS link_crc prove depth={depth['link_crc']} 1.5s")
    assert formal.main(["--only", "link_crc", "watchdog", "--out", str(out)]) == 1
    # a line per check as it ends (two workers: in either order), the report in the registry's
    lines = capsys.readouterr().out.splitlines()
    assert sorted(lines[:2]) == [
        f"FAIL watchdog prove depth={depth['watchdog']} 1.5s  (canned; "
        f"log {tmp_path / 'watchdog.log'})",
        f"PASS link_crc prove depth={depth['link_crc']} 1.5s"]
    report = (out / "formal.md").read_text()
    assert f"| `watchdog` | prove | {depth['watchdog']} | FAIL |" in report
    assert report.index("`link_crc`") < report.index("`watchdog`")


def _fake_checks(names):
    return [formal.Check(name, lambda: None, "prove", 2, "") for name in names]


def test_run_checks_runs_jobs_at_once_and_returns_the_checks_order(monkeypatch):
    # each fake waits for the other at a barrier: one at a time would break it
    barrier = threading.Barrier(2, timeout=10)
    ended = []

    def fake_run_check(check, **_):
        barrier.wait()
        time.sleep(0.05 if check.name == "a" else 0)
        return formal.FormalResult(check.name, "prove", 2, "PASS", 0.0, None)

    monkeypatch.setattr(formal, "run_check", fake_run_check)
    results = formal.run_checks(_fake_checks("ab"), jobs=2,
                                on_result=lambda r: ended.append(r.name))
    assert [r.name for r in results] == ["a", "b"]
    assert ended == ["b", "a"]


def test_run_checks_starts_the_longest_first_and_unknown_ones_before_all(monkeypatch):
    started = []

    def fake_run_check(check, **_):
        started.append(check.name)
        return formal.FormalResult(check.name, "prove", 2, "PASS", 0.0, None)

    monkeypatch.setattr(formal, "run_check", fake_run_check)
    results = formal.run_checks(_fake_checks(["short", "new", "long"]), jobs=1,
                                expected_s={"short": 1.0, "long": 300.0, "gone": 900.0})
    assert started == ["new", "long", "short"]
    assert [r.name for r in results] == ["short", "new", "long"]


def test_run_checks_stops_at_a_failing_worker_and_starts_nothing_more(monkeypatch):
    started = []

    def fake_run_check(check, **_):
        started.append(check.name)
        if check.name == "b":
            raise RuntimeError("broken spec")
        return formal.FormalResult(check.name, "prove", 2, "PASS", 0.0, None)

    monkeypatch.setattr(formal, "run_check", fake_run_check)
    with pytest.raises(RuntimeError, match="broken spec"):
        formal.run_checks(_fake_checks("abcd"), jobs=1)
    assert started == ["a", "b"]


def test_recorded_seconds_read_the_last_report(tmp_path):
    assert formal._recorded_seconds(tmp_path) == {}
    result = formal.FormalResult("link_crc", "prove", 2, "PASS", 12.5, tmp_path / "log")
    formal.write_reports([result], tmp_path)
    assert formal._recorded_seconds(tmp_path) == {"link_crc": 12.5}
    (tmp_path / "formal.json").write_text("{not json")
    assert formal._recorded_seconds(tmp_path) == {}


# --- a mutant for each proof that had none: caught by a trace, each by its own property -----

@pytest.mark.slow       # make test, not make check
def test_lockup_property_catches_a_parser_that_never_times_out(tmp_path):
    # the proof is 2-inductive; a trace from reset needs a frame begun (SYNC at step 0) and
    # timeout_cycles + 1 = 17 silent cycles after it (since reads 17 at step 18): the base
    # case run 19 steps deep
    spec = LinkSpec(check="lockup", parser_cls=NeverTimesOutParser)
    result = run_like("link_lockup", spec, tmp_path, mode="bmc", depth=19)
    assert_counterexample(result, {"lockup: hunting after timeout + 1 silent cycles"},
                          allowed={"invariant: idle counter is the gap so far"})


@pytest.mark.soak       # 90-123 s on a loaded machine: make soak, not make test
def test_crc_property_at_32_bytes_catches_a_crc_skipped_with_the_largest_buffer(tmp_path):
    # the mutant is the real parser at the board's buffer (FrameParser's own elaborate, which
    # link_crc proves) and skips the CRC at 32 bytes; the shortest frame, one byte a cycle:
    # bytes at steps 0-4, CHECK at 5, the request at 6
    spec = LinkSpec(check="crc", max_payload=32, parser_cls=CrcBlindAt32Parser)
    result = run_like("link_crc_max_payload_32", spec, tmp_path, mode="bmc", depth=7)
    caught = {name for name in result.failed if name.startswith("crc: ")
              and name.endswith(" crc ok")}
    assert caught, result.failed
    assert_counterexample(result, caught)


def test_limits_property_catches_a_range_check_narrower_than_the_samples(tmp_path):
    # the proof's own mode and depth: the base case finds a 24-bit sample misjudged at once
    spec = WatchdogSpec(watchdog_cls=NarrowCompareWatchdog, channels=8, sample_bits=24,
                        min_counts=100, max_counts=2 ** 24 - 100, max_missed_ticks=255)
    result = run_like("watchdog_limits", spec, tmp_path)
    assert_counterexample(result, {"no false alarm: a fault bit rises only after its condition"})


def _state_after_silence(parser_cls, timeout_cycles, silent_cycles):
    """Simulate a parser from reset: SYNC and a command byte, then no byte for
    ``silent_cycles`` cycles; return (the FSM state's name, the HUNT code's name)."""
    parser = parser_cls(timeout_cycles=timeout_cycles)
    fragment, regs = parser_internals(parser)
    m = Module()
    m.submodules.parser = fragment
    names = {code: name for name, code in regs["encoding"].items()}
    seen = {}

    async def testbench(ctx):
        ctx.set(parser.request.ready, 1)
        for byte in (link_format.SYNC, link_format.Command.START):
            ctx.set(parser.rx.valid, 1)
            ctx.set(parser.rx.payload, byte)
            await ctx.tick()
        ctx.set(parser.rx.valid, 0)
        seen["in_frame"] = names[ctx.get(regs["state"])]
        await ctx.tick().repeat(silent_cycles)
        seen["after"] = names[ctx.get(regs["state"])]

    sim = Simulator(m)
    sim.add_clock(1e-6)
    sim.add_testbench(testbench)
    sim.run()
    return seen


@pytest.mark.slow       # make test, not make check
def test_lockup_at_the_board_timeout_is_reached_by_a_parser_that_never_times_out():
    """The board-timeout proof's mutant has no counterexample a bounded check reaches (13,022
    steps from reset); its lock-up is shown by simulation instead, from reset, with the
    proof's own timeout: a frame cut after its command byte leaves the real parser hunting
    ``timeout + 1`` silent cycles later, and the mutant still in the frame."""
    silent = BOARD_TIMEOUT_CYCLES + 1
    real = _state_after_silence(FrameParser, BOARD_TIMEOUT_CYCLES, silent)
    mutant = _state_after_silence(NeverTimesOutParser, BOARD_TIMEOUT_CYCLES, silent)
    assert real["in_frame"] != "HUNT" and real["after"] == "HUNT", real
    assert mutant["in_frame"] == real["in_frame"] and mutant["after"] == real["in_frame"], mutant


@pytest.mark.slow       # make test, not make check
def test_lockup_proof_at_the_board_timeout_cannot_pass_a_parser_that_never_times_out(tmp_path):
    """Not a counterexample: at the board's timeout a trace from reset needs 13,022 steps, out
    of a bounded check's reach. What this shows is weaker, and said as such: the proof in its
    own mode and depth does not pass the mutant (UNKNOWN: its induction step breaks on the
    lock-up property), so ``link_lockup_board_timeout`` is not vacuous either; the counterexample
    is ``test_lockup_property_catches_a_parser_that_never_times_out`` at the small timeout."""
    spec = LinkSpec(check="lockup", timeout_cycles=BOARD_TIMEOUT_CYCLES,
                    parser_cls=NeverTimesOutParser)
    result = run_like("link_lockup_board_timeout", spec, tmp_path)
    assert result.status == "UNKNOWN", f"{result.status}: {result.detail}"
    assert "lockup: hunting after timeout + 1 silent cycles" in result.failed, result.failed
