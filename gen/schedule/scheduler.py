"""The list scheduler: every (operation, channel) at an issue cycle (:func:`schedule`), the
:class:`Schedule` with its microcode and register-file accesses, and the core's default
schedule and latency."""

import random
from dataclasses import dataclass, replace
from functools import cached_property

from ..checks import check_int, check_one_of
from ..design import derive
from .isa import TF, Kind, Program
from .pipeline import DEFAULT_PIPELINE, SCHEDULE_TRIES, Pipeline
from .program import build_program

__all__ = ["Issue", "Schedule", "RfAccess", "schedule", "SEARCH_SPREAD", "op_cycles",
           "default_schedule", "latency_cycles_for"]


@dataclass(frozen=True)
class Issue:
    cycle: int
    op: int                     # index into Program.channel_ops
    ch: int


@dataclass(frozen=True)
class Schedule:
    """Issue cycle of every (operation, channel) and of the tf step.

    Members
    -------
    program, pipeline, channels, read_ports
    issues : tuple of Issue, in issue order
    tf_cycle : int
    cycles : int
        Cycles from the first issue to the last write-back, inclusive.
    latency_cycles : int
        Clock edges from the one that accepts ``tick`` (and latches the sensors) to the one
        after which ``done`` is high and every output holds the tick's value: ``cycles + 1``.
    """
    program: Program
    pipeline: Pipeline
    channels: int
    read_ports: int
    issues: tuple
    tf_cycle: int
    cycles: int

    @property
    def latency_cycles(self):
        return self.cycles + 1

    def order(self):
        """Execution order: ("tf",) or (op, channel), the issue order of the hardware."""
        return self._order

    @cached_property
    def _order(self):
        # computed once: the interpreter walks it every tick
        events = [(i.cycle, 1, (self.program.channel_ops[i.op], i.ch)) for i in self.issues]
        events.append((self.tf_cycle, 0, (TF,)))
        return tuple(e[2] for e in sorted(events, key=lambda e: (e[0], e[1])))

    def swapped(self, first, second):
        """The schedule with the issue cycles of two instances, ``(op name, channel)`` each,
        exchanged (whether that is still legal is for the caller to check)."""
        ops = self.program.channel_ops
        key = {(ops[i.op].name, i.ch): i for i in self.issues}
        a, b = key[first], key[second]
        moved = {id(a): Issue(b.cycle, a.op, a.ch), id(b): Issue(a.cycle, b.op, b.ch)}
        issues = sorted((moved.get(id(i), i) for i in self.issues), key=lambda i: i.cycle)
        return replace(self, issues=tuple(issues))

    def microcode(self):
        """One word per cycle: ``(valid, op index, channel, tf)``."""
        words = [[0, 0, 0, 0] for _ in range(self.cycles)]
        for i in self.issues:
            words[i.cycle][:3] = [1, i.op, i.ch]
        words[self.tf_cycle][3] = 1
        return [tuple(w) for w in words]

    def rf_access(self):
        """The register-file accesses of each cycle, as the pipeline makes them (so the
        hardware can take its addresses from the microcode instead of decoding them): one
        :class:`RfAccess` per cycle. (An access after the last cycle, which only a schedule
        with its ``cycles`` cut short has, never happens, and is left out.)"""
        acc = [RfAccess() for _ in range(self.cycles)]
        ops, pipe = self.program.channel_ops, self.pipeline
        for i in self.issues:
            op = ops[i.op]
            for slot, kind in op.reads:
                c = i.cycle + pipe.read_offset(op, kind)
                if slot == op.a_fin or c >= self.cycles:
                    continue                # a_fin: the alternative of the A read, same cycle
                if getattr(acc[c], kind) is not None:
                    raise AssertionError(f"cycle {c}: two {kind} reads")
                setattr(acc[c], kind, (slot, i.ch))
                if kind == "a" and op.a_fin:
                    acc[c].a_fin = op.a_fin
            if op.dst is not None and i.cycle + pipe.write < self.cycles:
                acc[i.cycle + pipe.write].w = (op.dst, i.ch)
        if pipe.rf_bypass:
            # a read of the location written back in its own cycle is a bypass read (a
            # write-back comes strictly after the reads of the old value, so no other read
            # meets it); the scheduler allows it only where the pipeline does
            for c, a in enumerate(acc):
                for kind in ("a", "b"):
                    if a.w is not None and getattr(a, kind) == a.w:
                        setattr(a, f"bypass_{kind}", True)
                if a.bypass_a and a.a_fin:
                    raise AssertionError(f"cycle {c}: a bypass read where a_fin redirects A")
        return acc


@dataclass
class RfAccess:
    """One cycle's register-file accesses: ``b``/``a`` the (slot, channel) read on the B/A
    port (``None``: none), ``a_fin`` the slot A reads instead while the profile finishes, ``w``
    the (slot, channel) written back (when the operation writes); ``bypass_a``/``bypass_b``:
    the read takes the word written back in this cycle (``Pipeline.rf_bypass``)."""
    b: tuple = None
    a: tuple = None
    a_fin: str = None
    w: tuple = None
    bypass_a: bool = False
    bypass_b: bool = False


def schedule(program, channels, pipeline=None, read_ports=2, tries=1):
    """List-schedule every (operation, channel): cycle by cycle, issue the ready instance with
    the longest dependency path to the end of the tick (ties: program order).

    Resources per cycle: one issue, ``read_ports`` register-file reads (with two ports, one
    serves the B operands and one the A operands), one tf step. An instance is ready when every
    earlier instance (in program order) touching one of its registers is placed and the timing
    allows it: a read at least one cycle after the producer's write-back, a write-back no
    earlier than the cycle of an earlier read of the old value, and issue after the other
    instance, so that issue order is a valid program order (with ``Pipeline.rf_bypass`` a
    bypassed read may be in the write-back's cycle, and a write-back comes strictly after the
    old value's reads). An idle step waits for everything before it and holds everything after
    it back.

    ``tries`` > 1 searches: try k = 1, 2, ... adds to each instance's priority a perturbation
    drawn from ``random.Random(k)`` (up to :data:`SEARCH_SPREAD` cycles either way), and the
    shortest schedule wins (ties: the earliest try; try 0 is the plain list schedule). Greedy
    list scheduling leaves cycles unused where the issue slot and the read ports are nearly
    all taken, as at 3 channels; the search is deterministic, so the schedule is still a
    function of its arguments.
    """
    pipe = DEFAULT_PIPELINE if pipeline is None else pipeline
    check_one_of("read_ports", read_ports, (1, 2))
    check_int("tries", tries, 1, 100000)
    if tries == 1:
        return _schedule(program, channels, pipe, read_ports, tries)
    # a search takes a fraction of a second per call: kept per program and arguments
    key = (program.ops, tuple(program.slots.items()), program.word_bits, program.flag_bit,
           program.data_bits, channels, pipe, read_ports, tries)
    if key not in _SEARCHED:
        _SEARCHED[key] = _schedule(program, channels, pipe, read_ports, tries)
    return _SEARCHED[key]


_SEARCHED = {}


def _instances(program, channels):
    """Every instance in program order: ``("op", op, ch)``, ``("tf", None, None)``,
    ``("nop", op, None)``."""
    inst = []
    for op in program.ops:
        if op == TF:
            inst.append(("tf", None, None))
        elif op.kind is Kind.NOP:
            inst.append(("nop", op, None))
        else:
            inst.extend(("op", op, ch) for ch in range(channels))
    return inst


def _dependencies(inst, pipe, channels):
    """``deps[j] = [(i, delta)]``: instance ``j`` issues at least ``delta`` cycles after ``i``
    (read after write, write after read and write, the tf step, idle steps)."""
    read_offset = pipe.read_offset
    deps = [[] for _ in inst]
    last_w, reads_since = {}, {}
    dmax_writers, tf_index, barrier = [], None, None
    for j, (kind, op, ch) in enumerate(inst):
        if barrier is not None:
            deps[j].append((barrier, op_cycles(inst[barrier][1], channels)))
        if kind == "tf":
            # the tf segment of max |d| is folded in after the write-back
            deps[j] += [(i, pipe.dmax_fold) for i in dmax_writers]
            tf_index = j
            continue
        if kind == "nop":
            deps[j] += [(i, 1) for i in range(j)]
            barrier = j
            continue
        for slot, rk in op.reads:
            loc = (slot, ch)
            if loc in last_w:
                deps[j].append((last_w[loc], pipe.read_after_write(op, rk)))
        if op.dst is not None:
            loc = (op.dst, ch)
            for i, o in reads_since.get(loc, []):
                deps[j].append((i, pipe.write_after_read(o)))
            if loc in last_w:
                deps[j].append((last_w[loc], 1))
        if op.uses_profile_state:
            deps[j].append((tf_index, 1))
        for slot, rk in op.reads:
            reads_since.setdefault((slot, ch), []).append((j, read_offset(op, rk)))
        if op.dst is not None:
            last_w[(op.dst, ch)] = j
            reads_since[(op.dst, ch)] = []
        if op.dmax:
            dmax_writers.append(j)
    return deps, tf_index


def _heights(inst, deps, pipe):
    """The list scheduler's priority: the longest path (in cycles) from an instance to the end
    of the tick."""
    succ = [[] for _ in inst]
    for j, dl in enumerate(deps):
        for i, delta in dl:
            succ[i].append((j, delta))
    height = [0] * len(inst)
    for i in reversed(range(len(inst))):
        base = pipe.write if inst[i][0] == "op" else 0
        height[i] = max([base] + [delta + height[j] for j, delta in succ[i]])
    return height


def _schedule(program, channels, pipe, read_ports, tries):
    chops = program.channel_ops
    op_index = {id(op): k for k, op in enumerate(chops)}
    inst = _instances(program, channels)
    deps, tf_index = _dependencies(inst, pipe, channels)
    height = _heights(inst, deps, pipe)
    read_offset = pipe.read_offset

    def place(bias):
        placed = {}
        port_use = set()
        issued = set()
        remaining = set(range(len(inst)))
        prio = [h + b for h, b in zip(height, bias)]
        t = 0
        while remaining:
            ready = []
            for j in remaining:
                if all(i in placed and placed[i] + delta <= t for i, delta in deps[j]):
                    ready.append(j)
            # the global tf step and idle steps take no read port; an idle step takes the cycles
            for j in sorted(ready):
                kind, op, ch = inst[j]
                if kind == "tf":
                    placed[j] = t
                    remaining.discard(j)
                elif kind == "nop" and t not in issued:
                    n_cyc = op_cycles(op, channels)
                    for c in range(t, t + n_cyc):
                        issued.add(c)
                    placed[j] = t
                    remaining.discard(j)
            if t not in issued:
                best = None
                for j in ready:
                    kind, op, ch = inst[j]
                    if kind != "op" or j not in remaining:
                        continue
                    ports = [((0 if read_ports == 1 or rk == "b" else 1),
                              t + read_offset(op, rk)) for _, rk in op.reads]
                    if any(p in port_use for p in ports) or len(set(ports)) < len(ports) \
                            and not op.a_fin:
                        continue
                    if best is None or (prio[j], -j) > (prio[best[0]], -best[0]):
                        best = (j, ports)
                if best is not None:
                    j, ports = best
                    placed[j] = t
                    issued.add(t)
                    port_use.update(ports)
                    remaining.discard(j)
            t += 1
            if t > 100000:
                raise AssertionError("the scheduler made no progress")
        return placed

    def length(placed):
        ends = [placed[j] + pipe.write for j, x in enumerate(inst) if x[0] == "op"]
        ends += [placed[j] + op_cycles(x[1], channels) - 1 for j, x in enumerate(inst)
                 if x[0] == "nop"]
        return max(ends + [placed[tf_index]]) + 1

    placed = place([0] * len(inst))
    cycles = length(placed)
    for k in range(1, tries):
        rng = random.Random(k)
        trial = place([rng.uniform(-SEARCH_SPREAD, SEARCH_SPREAD) for _ in inst])
        if length(trial) < cycles:
            placed, cycles = trial, length(trial)
    issues = sorted((Issue(placed[j], op_index[id(op)], ch) for j, (kind, op, ch)
                     in enumerate(inst) if kind == "op"), key=lambda i: i.cycle)
    return Schedule(program=program, pipeline=pipe, channels=channels, read_ports=read_ports,
                    issues=tuple(issues), tf_cycle=placed[tf_index], cycles=cycles)


#: The largest perturbation (cycles of priority) of a search try (:func:`schedule`).
SEARCH_SPREAD = 4.0


def op_cycles(op, channels):
    """Issue slots an idle step takes: ``op.cycles`` per channel."""
    return op.cycles * channels


def default_schedule(design, read_ports=2, pipeline=None):
    """The schedule the core uses by default for ``design`` (``pipeline`` default
    :data:`DEFAULT_PIPELINE`; searched with :data:`SCHEDULE_TRIES`)."""
    pipe = DEFAULT_PIPELINE if pipeline is None else pipeline
    return schedule(build_program(design), design.cfg.channels, pipeline=pipe,
                    read_ports=read_ports, tries=SCHEDULE_TRIES.get(pipe, 1))


def latency_cycles_for(cfg, read_ports=2, pipeline=None):
    """Tick-to-done latency in cycles of the core for ``cfg`` (an :class:`AdrcConfig`): that of
    its default schedule (:func:`default_schedule`) with ``read_ports`` and ``pipeline``."""
    return default_schedule(derive(cfg), read_ports=read_ports,
                            pipeline=pipeline).latency_cycles
