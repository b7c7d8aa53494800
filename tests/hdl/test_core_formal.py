"""Formal properties of the core (hdl.core_formal), beyond the registry entries that
``tests/hdl/test_formal.py`` runs: deliberately broken cores, built here, that the properties
must catch (the proofs are not vacuous), a short timing check, and the facts about the formats
that the write-back proof's induction argument rests on."""

import dataclasses
from unittest import mock

import pytest
from amaranth.hdl import Const, Signal

from gen.config import preset
from gen.design import derive
from gen.schedule import SLOW_FABRIC_PIPELINE, Kind, Rf, default_schedule
from gen.stimulus import make_stimulus
from hdl import formal
from hdl._validating import silence_unused
from hdl.core import GAIN_NAMES, AdrcCore, AdrcEngine
from hdl.core import writeback as core_module  # the stages the mutants patch
from hdl.core_formal import (
    CHANNELS,
    CORE_PATH,
    PRESET,
    SBY_SCRIPT,
    CoreCover,
    CoreSpec,
)
from hdl.fixedpoint import clamp
from tests.helpers.amaranth_core import run_core_amaranth
from tests.helpers.formal_mutants import assert_counterexample, run_like

#: Steps of the short inputs check: the tick and its first operations (bu, the sample in e, z1,
#: z2, z3 write back by step 36 with one channel).
INPUTS_SHORT_DEPTH = 36


def mutant(engine_cls):
    """An :class:`AdrcCore` around a deliberately broken engine (the datapath, the sequencer
    and the probe live in :class:`AdrcEngine`; the core only adds the output registers)."""

    class MutantCore(AdrcCore):
        def __init__(self, cfg, **kwargs):
            super().__init__(cfg, **kwargs)
            self._engine = engine_cls(cfg, **kwargs)
            silence_unused(self._engine)

    MutantCore.__name__ = engine_cls.__name__.replace("Engine", "Core")
    return MutantCore


class NoSaturationEngine(AdrcEngine):
    """A write-back without saturation: the clamp passes the sum through (and the register
    keeps its low bits: it wraps)."""

    def elaborate(self, platform):
        with mock.patch.object(core_module, "clamp", lambda value, lo, hi: value):
            return super().elaborate(platform)


class EarlyDoneEngine(AdrcEngine):
    """``done`` one cycle early: the engine counts one cycle fewer than its schedule, while it
    still reports the schedule's latency."""

    def elaborate(self, platform):
        real = self._sched
        self._sched = dataclasses.replace(real, cycles=real.cycles - 1)
        try:
            return super().elaborate(platform)
        finally:
            self._sched = real


class MidTickGainEngine(AdrcEngine):
    """A gain write applied at once, inside a tick, instead of at the next accepted tick."""

    def elaborate(self, platform):
        m = super().elaborate(platform)
        # the gain registers are internal: found among the signals the module drives (a
        # private member of Amaranth's Module, acceptable for a mutant made in a test)
        driven = {sig.name: sig for sig in m._driving.keys()}
        for g in GAIN_NAMES:
            # a later assignment in the same domain takes priority over the one at the tick
            m.d.sync += driven[f"gain_{g}"].eq(driven[f"gain_{g}_next"])
        return m


class RefusedTickLatchesEngine(AdrcEngine):
    """A refused tick (while busy) latches the sensors all the same."""

    def elaborate(self, platform):
        m = super().elaborate(platform)
        driven = {sig.name: sig for sig in m._driving.keys()}     # as in MidTickGainEngine
        with m.If(self.tick):
            m.d.sync += [driven[f"y_{i}"].eq(getattr(self, f"sensor_{i}"))
                         for i in range(self.cfg.channels)]
        return m


class NarrowClampEngine(AdrcEngine):
    """A write-back that saturates one step inside its bounds (at ``lo + 1`` and ``hi - 1``)."""

    def elaborate(self, platform):
        with mock.patch.object(core_module, "clamp",
                               lambda value, lo, hi: clamp(value, lo + 1, hi - 1)):
            return super().elaborate(platform)


class BypassWordEngine(AdrcEngine):
    """The slow-fabric pipeline's bypass word rebuilt without a fal() word's sign flag."""

    def elaborate(self, platform):
        real = core_module.later_reg

        def later_reg(m, value, name):
            return Const(0, 1) if name == "flag_out_last" else real(m, value, name)
        with mock.patch.object(core_module, "later_reg", later_reg):
            return super().elaborate(platform)


class IdleWriteEngine(AdrcEngine):
    """A register-file write while idle, once: in the first cycle not busy (at power-up)."""

    def elaborate(self, platform):
        m = super().elaborate(platform)
        write_port = m.submodules.rf.write_ports[0]
        fired = Signal(name="mutant_fired")
        with m.If(~self.busy & ~fired):
            m.d.sync += fired.eq(1)
            # a later assignment in the same domain takes priority over the schedule's enable
            m.d.comb += write_port.en.eq(1)
        return m


NoSaturationCore = mutant(NoSaturationEngine)
NarrowClampCore = mutant(NarrowClampEngine)
EarlyDoneCore = mutant(EarlyDoneEngine)
MidTickGainCore = mutant(MidTickGainEngine)
RefusedTickLatchesCore = mutant(RefusedTickLatchesEngine)


@pytest.mark.soak       # 90-123 s on a loaded machine: make soak, not make test
def test_writeback_proof_cannot_pass_a_writeback_without_saturation(tmp_path):
    """``core_writeback`` itself (its spec, script, mode and depth) on a core that wraps where
    it should saturate: not a PASS. Not a counterexample either (UNKNOWN, the induction step
    breaks on the saturation property): a trace from reset needs a second tick with a large
    z3, some 95 steps (a bounded check from reset found none in 20); the trace is the next
    test's."""
    spec = CoreSpec(check="writeback", core_cls=NoSaturationCore)
    result = run_like("core_writeback", spec, tmp_path, name="no_saturation_proof")
    assert result.status == "UNKNOWN", f"{result.status}: {result.detail}"
    assert any(name.endswith("stores the sum, or the bound it passed")
               for name in result.failed), result.failed
    assert all(name.startswith("writeback: ") and not name.endswith("exact sum")
               for name in result.failed), result.failed


def test_a_writeback_without_saturation_is_reached_from_reset_in_simulation():
    """The write-back proof's mutant run from reset (the Amaranth simulator, random stimulus):
    the first tick past the initialising one already stores a sum past its bound (u outside
    the supply), so the states of the formal trace below are reached by the real core's
    inputs, not only by the induction's wider set. The same bench passes the real core
    (``tests/hdl/test_core.py``)."""
    cfg = preset("simulation")
    r = run_core_amaranth(cfg, make_stimulus("random", cfg, 7), 3, core_cls=NoSaturationCore)
    assert r["ticks"] == 3 and r["stalled"] is None
    assert any(m["key"] == "u" and m["tick"] == 1 for m in r["first"]), r["first"]


def test_writeback_property_catches_a_writeback_without_saturation(tmp_path):
    # A trace, from a set of initial states wider than reset: the register file's words free
    # (assumed inside their formats where read, as in the proof: states its induction step
    # covers, not shown reachable) and the first tick not the initialising one; the script
    # is the proof's plus that. Then t3 = b T^2 u + z3 passes its bound 13 cycles after the
    # tick (the register names are the core's internals: this test's business only).
    spec = CoreSpec(check="writeback", channels=1, core_cls=NoSaturationCore)
    spec.sby_script = (*SBY_SCRIPT, f"memory_map {CORE_PATH}/rf", "opt_clean",
                       f"setattr -unset init {CORE_PATH}/w:rf?*",
                       f"setattr -unset init {CORE_PATH}/w:init_done")
    result = formal.run(spec, name="no_saturation", mode="bmc", depth=16, work_dir=tmp_path)
    caught = {name for name in result.failed if name.startswith("writeback: ")
              and name.endswith("stores the sum, or the bound it passed")}
    assert caught, f"{result.status}: {result.failed}"
    assert_counterexample(result, caught, allowed={
        name for name in result.failed if name.endswith("value inside its slot's format")})


def test_writeback_property_catches_a_wrong_bypass_word(tmp_path):
    """The slow-fabric pipeline's write-back proof checks the bypass word too: rebuilt without
    the sign flag of a fal() word, the proof's base case finds a trace from reset."""
    core_cls = mutant(BypassWordEngine)
    spec = CoreSpec(check="writeback",
                    core_cls=lambda cfg, **kw: core_cls(cfg, pipeline=SLOW_FABRIC_PIPELINE,
                                                        **kw))
    result = run_like("core_writeback_slow_fabric", spec, tmp_path, name="bypass_word")
    assert_counterexample(result, {
        "writeback: the bypass word is the word written back a cycle before"})


@pytest.mark.slow       # make test, not make check
@pytest.mark.parametrize("check_name,core_cls", [
    ("core_idle", mutant(IdleWriteEngine)),
    ("core_idle_slow_fabric",
     lambda cfg, **kw: mutant(IdleWriteEngine)(cfg, pipeline=SLOW_FABRIC_PIPELINE, **kw))])
def test_idle_property_catches_a_write_while_idle(tmp_path, check_name, core_cls):
    """The idle proofs, in their own mode and depth, on a core that writes its register file
    once while idle: the base case finds it at the first step (were the probe's write enable
    tied low, the proof would pass it)."""
    result = run_like(check_name, CoreSpec(check="idle", core_cls=core_cls), tmp_path)
    assert_counterexample(result, {"idle: nothing written between done and the next tick"})


def test_timing_property_catches_done_one_cycle_early(tmp_path):
    # a whole tick of steps; ~10 s with the timing check's data path cut (TIMING_SBY_SCRIPT)
    spec = CoreSpec(check="timing", channels=1, core_cls=EarlyDoneCore)
    depth = spec.core.latency_cycles + 2
    result = formal.run(spec, name="early_done", mode="bmc", depth=depth, work_dir=tmp_path)
    assert result.status == "FAIL", result.detail
    assert "timing: done exactly latency cycles after each accepted tick" in result.failed


def test_inputs_property_catches_a_gain_applied_inside_a_tick(tmp_path):
    spec = CoreSpec(check="inputs", channels=1, core_cls=MidTickGainCore)
    # the first gain operation (bu) writes back 8 cycles after the tick
    result = formal.run(spec, name="mid_tick_gain", mode="bmc", depth=12, work_dir=tmp_path)
    assert result.status == "FAIL", result.detail
    assert any(name.startswith("inputs: ") and "of its tick's accepting edge" in name
               for name in result.failed), result.failed


def test_inputs_property_catches_a_refused_tick_that_latches_the_sensors(tmp_path):
    spec = CoreSpec(check="inputs", channels=1, core_cls=RefusedTickLatchesCore)
    # the innovation e reads the sample 24 cycles after the tick (one channel)
    result = formal.run(spec, name="refused_latches", mode="bmc", depth=28, work_dir=tmp_path)
    assert result.status == "FAIL", result.detail
    assert "inputs: e uses the sample of its tick's accepting edge" in result.failed


@pytest.mark.slow       # with core_cover's parts (make test, not make check)
def test_datapath_covers_miss_a_writeback_that_saturates_inside_its_bounds(tmp_path):
    """``core_cover_datapath`` (make test's share of ``core_cover``) can fail: with the clamp
    one step inside the bounds no write-back stores a bound it passed."""
    spec = CoreCover(part="datapath", core_cls=NarrowClampCore)
    result = formal.run(spec, name="narrow_clamp", mode="cover", depth=spec.depth,
                        work_dir=tmp_path)
    assert result.status == "FAIL", result.detail
    assert set(result.failed) == {"cover: a write-back saturates at its upper bound",
                                  "cover: a write-back saturates at its lower bound"}


@pytest.mark.slow       # with core_cover's parts (make test, not make check)
def test_sequencer_covers_need_a_whole_tick_under_the_cuts(tmp_path):
    """``core_cover_sequencer`` can fail, and the timing cuts leave the sequencer alone: one
    step short of a whole tick, ``done`` and the covers after it are not reached."""
    spec = CoreCover(part="sequencer")
    result = formal.run(spec, name="sequencer_short", mode="cover",
                        depth=spec.core.latency_cycles, work_dir=tmp_path)
    assert result.status == "FAIL", result.detail
    assert set(result.failed) == {"cover: done", "cover: an idle cycle after done",
                                  "cover: a gain written inside a tick"}


@pytest.mark.slow       # about 40 s on a loaded machine
def test_inputs_first_operations(tmp_path):
    """The inputs property over the first operations of a tick from reset, gain writes and
    ticks in every cycle (``make formal``'s ``core_inputs`` covers a whole tick)."""
    spec = CoreSpec(check="inputs", channels=1)
    result = formal.run(spec, name="inputs_short", mode="bmc", depth=INPUTS_SHORT_DEPTH,
                        work_dir=tmp_path)
    assert result.status == "PASS", f"{result.detail} (log {result.log_path})"


def test_formats_hold_the_reset_state_and_fit_the_data_port():
    """The induction over ticks starts from the reset state: every register word 0, which
    must lie inside every slot's format; a fal() word keeps its data below its flag bit."""
    prog = default_schedule(derive(preset(PRESET, channels=CHANNELS))).program
    for slot, fmt in prog.slots.items():
        assert fmt.min_raw <= 0 <= fmt.max_raw, slot
    flagged = {op.dst for op in prog.channel_ops if op.flag_out}
    assert flagged
    for slot in flagged:
        assert prog.slots[slot].width <= prog.data_bits < prog.word_bits, slot
    for op in prog.channel_ops:
        if op.kind is Kind.MAC and isinstance(op.b, Rf):
            assert prog.slots[op.b.slot].width <= prog.data_bits, op.name


def test_spec_rejects_bad_parameters():
    with pytest.raises(ValueError, match=r"check = 'speed' must be one of 'writeback', "
                                         r"'timing', 'idle', 'inputs'"):
        CoreSpec(check="speed")
    with pytest.raises(ValueError, match=r"check = 'inputs' needs runtime_gains = True"):
        CoreSpec(check="inputs", runtime_gains=False)


def test_registry_has_the_core_properties():
    checks = {check.name: check for check in formal.CHECKS}
    assert checks["core_writeback"].mode == "prove"
    assert checks["core_timing"].mode == "bmc"
    assert checks["core_cover"].mode == "cover" and not checks["core_cover"].quick
    for part in ("datapath", "sequencer"):
        check = checks[f"core_cover_{part}"]
        assert check.mode == "cover" and check.quick
        spec = CoreCover(part=part)
        assert check.depth == spec.depth
        silence_unused(spec, spec.core)
    assert checks["core_cover"].depth == checks["core_cover_sequencer"].depth
    spec = CoreSpec(check="timing")
    assert checks["core_timing"].depth == spec.depth >= 2 * spec.core.latency_cycles
    silence_unused(spec, spec.core)
