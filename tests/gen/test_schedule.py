"""The program as data: the schedule against the equations, the pipeline, and the RTL.

* :class:`gen.model.IntModel` (the program run in issue order) equals
  :class:`gen.model.EquationModel` (the fixed-point equations written out) on every output of
  every tick, for the swept configurations;
* every schedule respects the pipeline: checked here cycle by cycle, independently of the
  scheduler's own bookkeeping;
* changing the program (two independent operations swapped, an idle step inserted) moves the
  microcode, the latency and the model's order together, and the RTL built from the changed
  schedule still equals the model, with the same outputs as before.
"""

from dataclasses import replace

import pytest

import gen.schedule.scheduler as _scheduler_mod
from gen.config import preset
from gen.design import derive
from gen.model import EquationModel, IntModel
from gen.schedule import (
    DEFAULT_PIPELINE,
    SLOW_FABRIC_PIPELINE,
    TF,
    Ext,
    Gain,
    Intercept,
    Kind,
    Op,
    Pipeline,
    Pred,
    Rf,
    Slope,
    XMode,
    build_program,
    default_schedule,
    schedule,
)
from gen.stimulus import make_stimulus
from tests.helpers.amaranth_core import run_core_amaranth
from tests.helpers.configs import SWEEP

CONFIGS = {"simulation": preset("simulation"), **SWEEP}


@pytest.mark.parametrize("name", sorted(CONFIGS))
@pytest.mark.parametrize("mode", ["loop", "random", "corner"])
def test_program_equals_the_equations(name, mode):
    cfg = CONFIGS[name]
    d = derive(cfg)
    prog_model, eq_model = IntModel(cfg, d), EquationModel(cfg, d)
    stim = make_stimulus(mode, cfg, 5)
    next(stim)
    out, bad = None, []
    for t in range(1500):
        ys, start = stim.send(out)
        if start is not None:
            prog_model.request_start(start)
            eq_model.request_start(start)
        got, out = prog_model.tick(ys), eq_model.tick(ys)
        if got != out:
            bad.append((t, {k: (got[k], out[k]) for k in out if got[k] != out[k]}))
    assert not bad, bad[:3]


def _timing_violations(sched):
    """Replay the schedule cycle by cycle: every read after its producer's write-back, every
    write-back no earlier than the reads of the value it replaces (program order decides who
    is the producer), one issue and one write per cycle, and the read ports' capacity. With
    ``rf_bypass`` an add's B read and an A read (not one that ``a_fin`` redirects) may be in
    the write-back's own cycle, and a write-back must come after the old value's reads."""
    pipe, prog = sched.pipeline, sched.program
    ops = prog.channel_ops
    rank = {}
    for k, op in enumerate(prog.ops):
        rank[TF if op == TF else op.name] = k
    events = []           # (program rank, channel, kind, location, cycle)
    port = {}
    for i in sched.issues:
        op = ops[i.op]
        for slot, kind in op.reads:
            off = pipe.a_read if kind == "a" else (pipe.mac_read if op.kind == "mac"
                                                   else pipe.alu_read)
            byp = pipe.rf_bypass and (kind == "a" and not op.a_fin
                                      or kind == "b" and op.kind == "alu")
            events.append((rank[op.name], i.ch, "r", slot, i.cycle + off, byp))
            p = 0 if sched.read_ports == 1 or kind == "b" else 1
            port.setdefault((p, i.cycle + off), set()).add(op.name)
        if op.dst:
            events.append((rank[op.name], i.ch, "w", op.dst, i.cycle + pipe.write, False))
    bad = [k for k, users in port.items() if len(users) > 1]
    issue_cycles = [i.cycle for i in sched.issues]
    if len(set(issue_cycles)) != len(issue_cycles):
        bad.append("two issues in one cycle")
    for r1, ch1, k1, loc1, c1, _ in events:
        for r2, ch2, k2, loc2, c2, byp2 in events:
            if (ch1, loc1) != (ch2, loc2) or r1 >= r2 or "w" not in (k1, k2):
                continue
            # r1 comes first in program order
            if k1 == "w" and k2 == "r" and not (c2 > c1 or byp2 and c2 == c1):
                bad.append(("read before write", loc1, ch1, r1, r2))
            if k1 == "r" and k2 == "w" and not (c2 > c1 if pipe.rf_bypass else c2 >= c1):
                bad.append(("write before read", loc1, ch1, r1, r2))
            if k1 == "w" and k2 == "w" and not c2 > c1:
                bad.append(("writes reordered", loc1, ch1, r1, r2))
    return bad


@pytest.mark.parametrize("name", sorted(CONFIGS))
@pytest.mark.parametrize("ports", [1, 2])
@pytest.mark.parametrize("pipeline", [DEFAULT_PIPELINE, SLOW_FABRIC_PIPELINE],
                         ids=["default", "slow_fabric"])
def test_schedule_respects_the_pipeline(name, ports, pipeline):
    sched = default_schedule(derive(CONFIGS[name]), read_ports=ports, pipeline=pipeline)
    assert _timing_violations(sched) == []
    assert sched.latency_cycles == sched.cycles + 1


@pytest.mark.parametrize("ports", [1, 2])
def test_rf_access_holds_each_read_and_write_at_its_cycle(ports):
    """The register-file addresses the microcode carries (``Schedule.rf_access``) are the
    reads and write-backs of the issued operations at their pipeline offsets, nothing else;
    with one read port no cycle reads A and B (the port's one address field holds either)."""
    sched = default_schedule(derive(preset("simulation")), read_ports=ports)
    pipe, ops = sched.pipeline, sched.program.channel_ops
    acc = sched.rf_access()
    expected = {}
    for i in sched.issues:
        op = ops[i.op]
        for slot, kind in op.reads:
            if slot != op.a_fin:
                expected[(i.cycle + pipe.read_offset(op, kind), kind)] = (slot, i.ch)
        if op.a_fin:
            expected[(i.cycle + pipe.a_read, "a_fin")] = op.a_fin
        if op.dst:
            expected[(i.cycle + pipe.write, "w")] = (op.dst, i.ch)
    got = {(c, kind): getattr(a, kind) for c, a in enumerate(acc)
           for kind in ("a", "b", "a_fin", "w") if getattr(a, kind) is not None}
    assert got == expected
    if ports == 1:
        assert not [c for c, a in enumerate(acc) if a.a is not None and a.b is not None]


def test_a_broken_schedule_is_caught():
    """The replay above finds a read moved before its producer's write-back."""
    sched = default_schedule(derive(preset("simulation")))
    ops = sched.program.channel_ops
    e = next(i for i in sched.issues if ops[i.op].name == "e" and i.ch == 0)
    z1 = next(i for i in sched.issues if ops[i.op].name == "z1" and i.ch == 0)
    moved = [i if i is not z1 else type(i)(e.cycle + 1, z1.op, z1.ch) for i in sched.issues]
    broken = type(sched)(**{**sched.__dict__, "issues": tuple(moved)})
    assert any(v[0] == "read before write" for v in _timing_violations(broken)
               if isinstance(v, tuple))


def _order(sched):
    return [(item[0] if item[0] == TF else item[0].name, *item[1:]) for item in sched.order()]


def _first_legal_swap(sched):
    """Two adjacent issues of different operations whose exchange keeps the schedule legal."""
    ops = sched.program.channel_ops
    for a, b in zip(sched.issues, sched.issues[1:]):
        if ops[a.op].name != ops[b.op].name:
            cand = sched.swapped((ops[a.op].name, a.ch), (ops[b.op].name, b.ch))
            if _timing_violations(cand) == []:
                return cand, (ops[a.op].name, a.ch), (ops[b.op].name, b.ch)
    raise AssertionError("no legal swap of two adjacent operations")


def test_changing_the_schedule_moves_microcode_latency_and_model_together():
    cfg = preset("simulation")
    d = derive(cfg)
    prog = build_program(d)
    # the pipeline with the product in one stage and a two-stage shift (the default of the
    # schedules this test was written for)
    pipe = Pipeline(mul_stages=1, shift_stages=2)
    base = schedule(prog, cfg.channels, pipeline=pipe)
    swapped, first, second = _first_legal_swap(base)
    idle = schedule(prog.with_idle(after="z3", cycles=2), cfg.channels, pipeline=pipe)
    for changed in (swapped, idle):
        assert changed.microcode() != base.microcode()
        assert _order(changed) != _order(base)
        assert _timing_violations(changed) == []
    assert idle.latency_cycles > base.latency_cycles == swapped.latency_cycles
    assert _order(swapped).index(second) < _order(swapped).index(first)
    assert _order(base).index(first) < _order(base).index(second)
    # a program reordered (two independent operations) is a different microcode for the
    # same arithmetic
    reordered = schedule(prog.swapped("ep", "ev"), cfg.channels, pipeline=pipe)
    assert reordered.microcode() != base.microcode()
    # the RTL of each schedule equals the model of the same schedule, and the outputs are
    # those of the default program
    traces = {}
    for tag, sched in (("base", base), ("swapped", swapped), ("idle", idle),
                       ("reordered", reordered)):
        r = run_core_amaranth(cfg, make_stimulus("loop", cfg, 8), 120, sched=sched)
        assert r["mismatches"] == 0, (tag, r["first"])
        assert set(r["latencies"]) == {sched.latency_cycles}, tag
        traces[tag] = r["trace"]
    assert traces["swapped"] == traces["base"] == traces["idle"] == traces["reordered"]


def test_bad_schedule_parameters_rejected():
    d = derive(preset("simulation"))
    with pytest.raises(ValueError, match=r"read_ports = 3 must be one of 1, 2"):
        schedule(build_program(d), 3, read_ports=3)
    with pytest.raises(ValueError, match=r"mul_stages = 0 is out of range: allowed "
                                         r"1 <= mul_stages <= 2"):
        Pipeline(mul_stages=0)
    with pytest.raises(ValueError, match=r"shift_stages = 3 is out of range"):
        Pipeline(shift_stages=3)
    with pytest.raises(ValueError, match=r"a_stages = 3 is out of range: allowed "
                                         r"1 <= a_stages <= 2"):
        Pipeline(a_stages=3)
    with pytest.raises(ValueError, match=r"clamp_stages = 0 is out of range"):
        Pipeline(clamp_stages=0)
    with pytest.raises(TypeError, match=r"early_controls must be a bool, not 1"):
        Pipeline(early_controls=1)
    with pytest.raises(TypeError, match=r"rf_bypass must be a bool, not 'yes'"):
        Pipeline(rf_bypass="yes")
    with pytest.raises(TypeError, match=r"shift_stages must be an integer, not True"):
        Pipeline(shift_stages=True)
    with pytest.raises(ValueError, match=r"tries = 0 is out of range: allowed "
                                         r"1 <= tries <= 100000"):
        schedule(build_program(d), 3, tries=0)
    with pytest.raises(TypeError, match=r"tries must be an integer, not 2.0"):
        schedule(build_program(d), 3, tries=2.0)


def test_bypass_reads_are_what_the_slow_pipeline_schedule_relies_on():
    """The slow pipeline's schedule reads in write-back cycles (the microcode's bypass bits
    say which), and the same issue cycles without the bypass are caught by the replay."""
    sched = default_schedule(derive(preset("simulation")), pipeline=SLOW_FABRIC_PIPELINE)
    acc = sched.rf_access()
    bypassed = [c for c, a in enumerate(acc) if a.bypass_a or a.bypass_b]
    assert bypassed and all(acc[c].w in (acc[c].a, acc[c].b) for c in bypassed)
    assert not [a for a in acc if a.bypass_b and a.b is None or a.bypass_a and a.a is None]
    without = replace(sched, pipeline=replace(sched.pipeline, rf_bypass=False))
    assert any(v[0] == "read before write" for v in _timing_violations(without)
               if isinstance(v, tuple))
    # and a pipeline without the bypass has no bypass bits
    plain = default_schedule(derive(preset("simulation")))
    assert not [a for a in plain.rf_access() if a.bypass_a or a.bypass_b]


def test_the_search_is_deterministic_and_never_longer():
    d = derive(preset("simulation"))
    prog = build_program(d)
    for pipe in (DEFAULT_PIPELINE, SLOW_FABRIC_PIPELINE):
        plain = schedule(prog, 3, pipeline=pipe)
        searched = schedule(prog, 3, pipeline=pipe, tries=60)
        _scheduler_mod._SEARCHED.clear()            # computed afresh, not from the cache
        again = schedule(prog, 3, pipeline=pipe, tries=60)
        assert searched.cycles <= plain.cycles
        assert again.issues == searched.issues and again.tf_cycle == searched.tf_cycle
        assert _timing_violations(searched) == []


def test_an_unknown_source_or_kind_is_refused_when_the_program_is_built():
    with pytest.raises(TypeError, match=r"operation bad: b = \('rf', 'u'\) is not one of Rf, "
                                        r"Ext or None"):
        Op("bad", Kind.ALU, b=("rf", "u"))
    with pytest.raises(TypeError, match=r"operation bad: kind = 'mac' is not a Kind \(allowed: "
                                        r"MAC, ALU, NOP\)"):
        Op("bad", "mac", coef=Gain("l1"), b=Rf("e"))
    with pytest.raises(TypeError, match=r"operation bad: a = Slope\(table='p'\) is not one of "
                                        r"Rf, Ext, Intercept or None"):
        Op("bad", Kind.ALU, a=Slope("p"))
    with pytest.raises(TypeError, match=r"coef = Intercept\(table='v'\) is not one of Gain"):
        Op("bad", Kind.MAC, coef=Intercept("v"), b=Rf("e"))
    with pytest.raises(TypeError, match=r"init = Rf\(slot='u'\) is not one of Zero, Ext"):
        Op("bad", Kind.ALU, init=Rf("u"))
    with pytest.raises(TypeError, match=r"x = 'neg' is not a XMode"):
        Op("bad", Kind.ALU, b=Rf("u"), x="neg")
    with pytest.raises(TypeError, match=r"pred = 'run' is not a Pred"):
        Op("bad", Kind.ALU, b=Rf("u"), pred="run")
    with pytest.raises(TypeError, match=r"operation bad: a multiply needs a coef and a b"):
        Op("bad", Kind.MAC, b=Rf("u"))
    with pytest.raises(ValueError, match=r"Slope: table = 'w' is not one of p, v"):
        Slope("w")
    with pytest.raises(ValueError, match=r"Ext: signal = 'u' is not one of y, tgt"):
        Ext("u", 0)
    # the program itself is typed throughout
    prog = build_program(derive(preset("simulation")))
    ops = prog.channel_ops
    assert {type(op.kind) for op in ops} == {Kind} and {type(op.x) for op in ops} == {XMode}
    assert {type(op.pred) for op in ops} == {Pred}


def test_the_default_pipeline_is_the_cores():
    assert Pipeline() == DEFAULT_PIPELINE == Pipeline(mul_stages=2, shift_stages=1)
    d = derive(preset("simulation"))
    assert schedule(build_program(d), 3) == default_schedule(d)
