"""Fault injection in closed loop on the simulated board (``make faults``).

Every fault runs on the one board simulation (:class:`sim.board_sim.BoardSimulation`: the board
design on Verilator, the single voice coil in MuJoCo on its pins) and is seen by the host only
through the real protocol (:class:`boards.host.tool.Board` over :class:`sim.board_sim.BoardLink`).
One scenario per fault, in board time (``T`` = one control period, 48 us):

1. the board starts and holds the slider where it rests (``SETTLE_S``);
2. an ordinary maneuver (``MOVE_COUNTS`` up) gives the reference: the largest step of the bridge
   voltage between consecutive periods that a new target causes (``new_target_step_v``);
3. the fault is injected for ``FAULT_S`` while the slider holds at that target;
   ``START_AFTER_S`` into it the host commands the move back (START), as an operator would, so
   that a fault the board does not detect shows its consequence on a maneuver; the host polls
   READ_STATUS every ``POLL_S``;
4. the fault ends; the host reads the status, clears (CLEAR_FAULTS) and the board restarts;
   ``recovery_step_v`` is the largest period-to-period bridge step over ``RECOVERY_S`` after
   the clear, to be compared with ``new_target_step_v``;
5. a last maneuver after the recovery: its log is compared with the IntModel restarted on the
   samples of the restart (every logged value of every tick; ``recovery_bit_exact``). Only a
   latched fault restarts the core; after an undetected one there is nothing to recover from
   (the table says n/a).

Times come from the per-period records (:meth:`BoardSimulation.records`): window ``k`` of the
bridge follows conversion ``k``; ``detect_periods`` is the number of windows from the first bad
conversion to the one whose LEDs show the fault latched (0: the fault is latched in the window
of the bad sample), ``zero_v_periods`` to the first window whose mean bridge voltage is 0 and
stays 0 until the clear. The cycle-level bound (``safe`` one cycle after a bad sample) is the
watchdog's proof (``make formal``); the bridge can follow only at its PWM period boundary.

Faults (:data:`FAULTS`): the sensor stuck at its last reading, a dropout of the ADC (its data
line floating high: every word 0xFFFF), out of range (the beam blocked: 0 counts), an impulse
noise burst in range (and one that reaches a rail), the coil open (no force: the actuator's
gear set to 0 in the plant), a supply sag to half (the coil gets half the bridge's voltage).
The board senses neither coil current nor supply. It watches the observer instead: the
watchdog's disturbance limit (:func:`hdl.board.default_disturbance_limit_volts`: ``|z3| / b``
above 18 V, halfway between the most a planned maneuver may meet and the ``b * supply`` a dead
loop converges to) catches the faults that cut the coil's effect on the sensed position (an
open coil, a stuck sensor) once the loop tries to move. The table says which faults still go
undetected and what they do (``deviation_um``: the largest distance of the true slider from
the healthy run's, before detection; the largest bridge voltage, the time at the voltage limit,
the largest coil current). The stale check (no sample in ``max_missed_ticks`` periods) cannot
be reached from the pins: the board's SPI master clocks every frame itself, so a silent ADC
delivers a word at a rail (the dropout row), never no word; the stale check guards the board's
own reader, and its proof is the watchdog's.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pathlib
import time

import numpy as np
import pywellen

from boards.host import Board
from gen import cli, design_file
from gen.board import BoardConfig
from gen.design import derive
from hdl._validating import check_only
from hdl.board import LED_BITS, BoardTop
from hdl.io import Fault, Result
from sim.board_sim import BoardLink, BoardSimulation, restart_matches
from sim.plant import PlantConfig
from sim.rtl import REPO

__all__ = ["FaultCase", "FAULTS", "HEALTHY", "run_case", "run_all", "write_report", "main"]

#: The board: the default one with a fast UART and a short log (the scenarios read many logs);
#: ``python -m sim.board_sim --baud 3125000 --log-depth 512`` is the same build.
BOARD = BoardConfig(sensor="ext_adc", baud=3_125_000, log_depth=512)
#: What a fault run changes in a design's board: the scenario polls and reads logs at
#: :data:`BOARD`'s link speed and log depth (recorded in the design's source).
FAULT_BOARD_OVERRIDES = (("--baud", "board", "baud", BOARD.baud),
                         ("--log-depth", "board", "log_depth", BOARD.log_depth))


def fault_design(design):
    """``design`` (a :class:`gen.design_file.DesignFile`, default the experiment preset) as
    the fault runs build it: :data:`FAULT_BOARD_OVERRIDES` applied; one channel only (the
    scenarios move and read one slider)."""
    design = design or design_file.preset("experiment")
    if design.controller.channels != 1:
        raise cli.UsageError(f"--design {design.source}: {design.controller.channels} "
                             f"channels: the fault scenarios need a 1-channel design")
    if (design.board.baud, design.board.log_depth) == (BOARD.baud, BOARD.log_depth):
        return design
    return design_file.resolve_design(
        argparse.Namespace(design=design), overrides=FAULT_BOARD_OVERRIDES)
SETTLE_S = 0.010
MOVE_COUNTS = 3000          # 0.55 mm at 5.46 counts/um
MOVE_S = 0.030
FAULT_S = 0.030
#: The host commands the move back this long after the fault began.
START_AFTER_S = 0.005
POLL_S = 0.0005
RECOVERY_S = 0.020
#: Impulse noise: a burst of this many samples, each this far off the true reading.
BURST_SAMPLES = 5
BURST_COUNTS = 2000
SAG_FRACTION = 0.5
FAULT_LEDS = 1 << LED_BITS.index("fault")


@dataclasses.dataclass(frozen=True)
class FaultCase:
    """One fault: what the ADC converts and what the coil gets while it lasts.

    ``sensor(k, counts, held) -> counts`` (``k``: conversions since the fault began, ``held``:
    the last reading before it), ``coil(volts) -> volts``; ``open_coil``: the plant's actuator
    gear is 0 while the fault lasts (no force, no back-EMF)."""
    name: str
    description: str
    sensor: object = None
    coil: object = None
    open_coil: bool = False


def _burst(k, counts, held, rail=False):
    if k >= BURST_SAMPLES:
        return counts
    sign = 1 if k % 2 == 0 else -1
    off = [c + sign * (70000 if rail else BURST_COUNTS) for c in counts]
    return [min(65535, max(0, c)) for c in off]


#: The scenario without a fault: the reference of ``deviation_um``.
HEALTHY = FaultCase("none", "no fault (the reference run)")

FAULTS = {f.name: f for f in (
    FaultCase("stuck", "sensor stuck at its last reading (in range)",
              sensor=lambda k, counts, held: held),
    FaultCase("dropout", "ADC dropout: its data line floats high, every word 0xFFFF",
              sensor=lambda k, counts, held: [0xFFFF] * len(counts)),
    FaultCase("out_of_range", "sensor out of range: beam blocked, 0 counts",
              sensor=lambda k, counts, held: [0] * len(counts)),
    FaultCase("burst", f"impulse noise burst in range: {BURST_SAMPLES} samples of "
                       f"+-{BURST_COUNTS} counts",
              sensor=_burst),
    FaultCase("burst_rail", f"impulse noise burst to the rails: {BURST_SAMPLES} samples",
              sensor=lambda k, counts, held: _burst(k, counts, held, rail=True)),
    FaultCase("coil_open", "coil open: no force (plant actuator gear 0)", open_coil=True),
    FaultCase("supply_sag", f"supply sag to {SAG_FRACTION:.0%}: the coil gets "
                            f"{SAG_FRACTION:.0%} of the bridge voltage",
              coil=lambda volts: [SAG_FRACTION * v for v in volts]),
)}


def _make_sim(build_root, seed, design=None, *, trace=False):
    design = fault_design(design)
    cfg = design.controller
    plant = PlantConfig.for_design(design, seed=seed)
    return cfg, BoardSimulation(cfg, design.board, plant, build_root, record=True,
                                trace=trace, log=lambda *a: None, core=design.core)


def _max_step(volts):
    return float(np.max(np.abs(np.diff(volts)))) if len(volts) > 1 else 0.0


def run_case(case, build_root, *, seed=7, design=None):
    """Run ``case``'s scenario (module docstring) on ``design`` (default the experiment
    preset; :func:`fault_design`); returns ``(row, records)``: its row of the fault table and
    the simulation's records."""
    cfg, sim = _make_sim(build_root, seed, design)
    try:
        return _scenario(case, cfg, sim)
    finally:
        sim.close()


def _scenario(case, cfg, sim):
    T = cfg.period_s
    board = Board(BoardLink(sim), baud=sim.board.board.baud)
    layout = sim.board.layout
    link = board.link
    link.sleep(SETTLE_S)
    rest = board.status()["sensor_0"]
    up, down = rest + MOVE_COUNTS, rest

    # 2. the ordinary new target: its largest period-to-period voltage step
    board.set_targets([up])
    move_at = sim.periods
    assert board.start() == Result.OK
    link.sleep(MOVE_S)
    new_target_step = _max_step(sim.records()["bridge_volts"][move_at:, 0])

    # 3. the fault
    gear = float(sim.plant.model.actuator_gear[0, 0])
    fault_conv = sim.periods + 1          # the conversion the hook changes first
    held = [int(c) for c in sim.records()["adc_words"][-1]]
    if case.sensor is not None:
        sim.sensor_hook = lambda period, counts: case.sensor(period + 1 - fault_conv, counts, held)
    if case.coil is not None:
        sim.coil_hook = lambda period, volts: case.coil(volts)
    if case.open_coil:
        sim.plant.model.actuator_gear[0, 0] = 0.0
    polls, start_result = [], None
    fault_end = sim.periods + round(FAULT_S / T)
    board.set_targets([down])
    while sim.periods < fault_end:
        link.sleep(POLL_S)
        status = board.status()
        polls.append((sim.periods, status["faults"]))
        if start_result is None and sim.periods >= fault_conv + round(START_AFTER_S / T):
            start_period = sim.periods
            start_result = Result(board.start())
    sim.sensor_hook = sim.coil_hook = None
    sim.plant.model.actuator_gear[0, 0] = gear
    link.sleep(0.001)
    latched = board.status()
    # The log of the START during the fault (or, if it was refused, of the first move): the
    # observer's z3 as a disturbance voltage z3 / (b T^2), for a detector's threshold.
    during = board.read_log(layout)
    z3_volts = max(abs(e["z3"]) for e in during) / derive(cfg).coefs.bt2.value

    # 4. clear and recover
    clear_at = sim.periods
    assert board.clear_faults() == Result.OK
    cleared = board.status()
    link.sleep(RECOVERY_S)
    rec = sim.records()
    recovery_step = _max_step(rec["bridge_volts"][clear_at:, 0])

    # 5. a maneuver after the recovery, against the IntModel restarted on the restart's samples
    board.set_targets([up])
    after = board.status()
    exact = None
    if latched["faults"] and after["faults"] == 0 and board.start() == Result.OK:
        link.sleep(BOARD.log_depth * T + 0.002)
        entries = board.read_log(layout)
        rec = sim.records()
        exact = restart_matches(cfg, layout, rec["adc_words"].tolist(), clear_at, entries, up)
    rec = sim.records()
    row = _row(case, cfg, rec, fault_conv, fault_end, clear_at, polls, start_result, latched,
               cleared, new_target_step, recovery_step, exact, move_at)
    row["max_z3_volts"] = z3_volts
    # A fault that shows only when the loop moves: detection counted from the START too.
    row["detect_after_start_ms"] = (None if not row["detected"] or start_result != Result.OK
                                    else (fault_conv + row["detect_periods"] - start_period)
                                    * T * 1e3)
    if case.open_coil:
        row["max_abs_coil_current_a"] = None    # an open coil carries none (the plant's model
        # of the coil still integrates V/R with the gear at 0)
    return row, rec


def _row(case, cfg, rec, fault_conv, fault_end, clear_at, polls, start_result, latched, cleared,
         new_target_step, recovery_step, exact, move_at):
    T = cfg.period_s
    leds = rec["leds"]
    bridge = rec["bridge_volts"][:, 0]
    fault_windows = range(fault_conv, clear_at)
    detect = next((k for k in fault_windows if leds[k] & FAULT_LEDS), None)
    zero = None
    if detect is not None:
        zero = next((k for k in range(detect, clear_at) if np.all(bridge[k:clear_at] == 0.0)),
                    None)
    host_seen = next((p for p, f in polls if f), None)
    saturated = np.abs(bridge[fault_conv:clear_at]) >= 0.99 * cfg.supply_volts
    current = rec["coil_current_a"][:, 0]
    return {
        "fault": case.name, "description": case.description,
        "detected": detect is not None,
        "fault_flags": latched["faults"],
        "detect_periods": None if detect is None else detect - fault_conv,
        "zero_v_periods": None if zero is None else zero - fault_conv,
        "zero_v_after_detect_periods": None if zero is None else zero - detect,
        "host_seen_ms": None if host_seen is None else (host_seen - fault_conv) * T * 1e3,
        "start_during_fault": None if start_result is None else start_result.name,
        "status_latched": latched, "status_cleared": cleared,
        "frames_ok": latched["frames_ok"],
        "link_errors": sum(latched[k] for k in ("crc_errors", "length_errors",
                                                "unknown_commands", "timeouts",
                                                "garbage_bytes", "overruns")),
        "saturated_ms": float(np.sum(saturated) * T * 1e3),
        "max_abs_bridge_v_during": float(np.max(np.abs(bridge[fault_conv:clear_at]))),
        "max_abs_coil_current_a": float(np.max(np.abs(current[fault_conv:clear_at]))),
        "new_target_step_v": new_target_step,
        "recovery_step_v": recovery_step,
        "recovery_within_bound": recovery_step <= new_target_step,
        "recovery_restart_offsets": exact,
        "recovery_bit_exact": None if exact is None else bool(exact),
        "periods": {"move": move_at, "fault": fault_conv, "fault_end": fault_end,
                    "clear": clear_at},
    }


def run_all(build_root, names=None, *, seed=7, log=print, design=None):
    """The rows of ``names`` (default all :data:`FAULTS`), each with ``deviation_um``: the
    largest distance of the true slider from where the healthy board (:data:`HEALTHY`, same
    seed: identical up to the fault) had it, from the fault to its detection, or, undetected,
    to the end of the recovery window (what the fault did before the board went safe)."""
    t0 = time.perf_counter()
    reference, healthy = run_case(HEALTHY, build_root, seed=seed, design=design)
    reference["deviation_um"] = 0.0
    log(f"faults: reference run: {time.perf_counter() - t0:.1f} s")
    rows = [reference]
    cfg = fault_design(design).controller
    gain_counts_per_um = cfg.sensor_gain_counts_per_um
    for name in names or FAULTS:
        t0 = time.perf_counter()
        row, rec = run_case(FAULTS[name], build_root, seed=seed, design=design)
        p = row["periods"]
        end = (p["fault"] + row["detect_periods"] + 1 if row["detected"]
               else p["clear"] + round(RECOVERY_S / cfg.period_s))
        n = min(end, len(rec["true_counts"]), len(healthy["true_counts"]))
        dev = np.abs(rec["true_counts"][p["fault"]:n, 0] - healthy["true_counts"][p["fault"]:n, 0])
        row["deviation_um"] = float(np.max(dev)) / gain_counts_per_um
        rows.append(row)
        log(f"faults: {name}: {time.perf_counter() - t0:.1f} s")
    return rows


def _fmt(value, spec="{}"):
    return "-" if value is None else spec.format(value)


def zero_volt_cycles(build_root, fst_path, *, seed=7, design=None):
    """Cycle-level timing of a range fault from an FST of the board (the trace build).

    The slider holds ``MOVE_COUNTS`` up (the bridge at its holding voltage), then the ADC
    reads 0 counts. Returns the cycles from the clock edge that registers the bad sample
    (the watchdog's ``sample_valid``) to ``safe`` and to the PWM's first period with the 0 V
    on-time (its ``on_0`` register at half the period), and the PWM period.
    """
    cfg, sim = _make_sim(build_root, seed, design, trace=True)
    try:
        board = Board(BoardLink(sim), baud=sim.board.board.baud)
        board.link.sleep(SETTLE_S)
        board.set_targets([board.status()["sensor_0"] + MOVE_COUNTS])
        board.start()
        board.link.sleep(MOVE_S)
        sim.hw.trace(fst_path)
        sim.sensor_hook = lambda period, counts: [0] * len(counts)
        for _ in range(4):
            sim.step()
        sim.hw.trace(None)
        period = sim.board.pwm.period
    finally:
        sim.close()
    wave = pywellen.Waveform(str(fst_path))
    vars_ = {v.full_name: v for v in wave.all_vars()}

    def one(suffix):
        hits = [name for name in vars_ if name.endswith(suffix)]
        if len(hits) != 1:
            raise ValueError(f"{len(hits)} signals end in {suffix!r}: {hits[:4]}")
        return [(int(t), int(v)) for t, v in vars_[hits[0]].tv]

    safe = one(".watchdog.safe")
    t_safe = next(t for t, v in safe if v == 1)
    valid = [t for t, v in one(".watchdog.sample_valid") if v and t < t_safe]
    t_sample = valid[-1]
    on = one(".pwm.on_0")
    t_zero = next(t for t, v in on if t > t_safe and v == period // 2)
    clock_ps = 1e12 / cfg.clock_hz
    return {"sample_to_safe_cycles": round((t_safe - t_sample) / clock_ps),
            "sample_to_zero_v_cycles": round((t_zero - t_sample) / clock_ps),
            "pwm_period_cycles": period}


def _yes_no(flag):
    return "n/a" if flag is None else "yes" if flag else "**no**"


def write_report(rows, out_dir, cycles=None, provenance=None, design=None):
    """``faults.md`` and ``faults.json`` in ``out_dir``; ``cycles``: :func:`zero_volt_cycles`'s
    result, or None; ``provenance`` (:func:`gen.cli.provenance`) and the design
    (:func:`fault_design`'s, described) into ``faults.json``."""
    design = fault_design(design)
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    load = os.getloadavg()
    (out / "faults.json").write_text(json.dumps({"rows": rows, "cycles": cycles,
                                                 "load_average": load,
                                                 "provenance": provenance,
                                                 "design": design.describe()},
                                                indent=1, default=str))
    lines = [
        "# Fault injection in closed loop", "",
        "The simulated board (`sim.board_sim`: BoardTop on Verilator, the single voice coil in "
        f"MuJoCo), design {design.source} (hash {design.hash}), 1 channel, external 16-bit "
        f"ADC, UART at {design.board.baud:,.0f} baud; the host's view through the real "
        f"protocol (READ_STATUS every "
        f"{POLL_S * 1e3:g} ms). Scenario: `sim/faults.py`. A fault lasts {FAULT_S * 1e3:g} ms "
        f"while the slider holds {MOVE_COUNTS} counts above its rest; "
        f"{START_AFTER_S * 1e3:g} ms into it the host commands the move back (START). "
        "Periods are control periods (48 us); "
        "detection and 0 V are counted from the window of the first bad conversion "
        "(0 = the same window). Frames ok / link errors: the parser's counters in the status "
        "read after the fault (every request of the run answered, none lost).", "",
        "| fault | detected (flags) | detect / 0 V (periods) | detect after START (ms) | "
        "host sees (ms) | START during fault | frames ok / link errors | deviation (um) | "
        "max V / at limit (ms) / max I (A) | max z3/b (V) | "
        "recovery step (V) | new-target step (V) | recovery bit-exact (restart offsets) |",
        "|---|---|---|---:|---|---|---|---:|---|---:|---:|---:|---|"]
    for r in rows:
        flags = Fault(r["fault_flags"] & 0xFF).name if r["fault_flags"] else "-"
        lines.append(
            f"| {r['description']} | "
            f"{'yes' if r['detected'] else 'no' if r['fault'] == HEALTHY.name else '**no**'} "
            f"({flags}, {r['fault_flags']:#06x}) | {_fmt(r['detect_periods'])} / "
            f"{_fmt(r['zero_v_periods'])} | {_fmt(r['detect_after_start_ms'], '{:.2f}')} | "
            f"{_fmt(r['host_seen_ms'], '{:.2f}')} | "
            f"{r['start_during_fault']} | {r['frames_ok']} / {r['link_errors']} | "
            f"{r['deviation_um']:.0f} | "
            f"{r['max_abs_bridge_v_during']:.1f} / {r['saturated_ms']:.2f} / "
            f"{_fmt(r['max_abs_coil_current_a'], '{:.2f}')} | {r['max_z3_volts']:.1f} | "
            f"{r['recovery_step_v']:.2f} | "
            f"{r['new_target_step_v']:.2f} | "
            f"{_yes_no(r['recovery_bit_exact'])} {_fmt(r['recovery_restart_offsets'])} |")
    if cycles is not None:
        lines += ["", f"Cycle level (an FST of the range fault, `zero_volt_cycles`): `safe` "
                  f"{cycles['sample_to_safe_cycles']} cycle(s) after the clock edge that "
                  f"registers the bad sample; the bridge's 0 V on-time from the PWM period "
                  f"that begins {cycles['sample_to_zero_v_cycles']} cycles after it (the PWM "
                  f"period, {cycles['pwm_period_cycles']} cycles, is never cut short: within "
                  "one control period of detection by construction)."]
    lines += ["", f"Machine load average {load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f} at the "
              "end (2 cores, shared)."]
    (out / "faults.md").write_text("\n".join(lines) + "\n")
    return out / "faults.md"


def build_parser():
    ap = cli.Parser(prog="python -m sim.faults", description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(REPO / "build" / "reports"), type=cli.output_dir())
    ap.add_argument("--build", default=str(REPO / "build" / "board_sim"), type=cli.output_dir(),
                    help="the board harness's build cache")
    design_file.add_design_arguments(ap, default_preset="experiment")
    ap.add_argument("--faults", default=",".join(FAULTS), type=cli.list_of(
        cli.choice(*FAULTS), max_items=len(FAULTS)), help="comma-separated faults to inject")
    ap.add_argument("--seed", type=cli.int_range(0, 2**63 - 1), default=7,
                    help="sensor noise seed")
    ap.add_argument("--no-cycles", action="store_true",
                    help="skip the cycle-level FST measurement (it needs the trace build)")
    return ap


def main(argv=None):
    return cli.run(build_parser(), _main, argv, with_provenance=True)


def _main(args, prov):
    design = fault_design(design_file.resolve_design(args))   # checked before any build
    with cli.usage_errors(f"--design {design.source}"):
        check_only(BoardTop, design.controller, design.board, design.core)
        PlantConfig.for_design(design, seed=args.seed)
    rows = run_all(args.build, args.faults, seed=args.seed, design=design)
    cycles = None
    if not args.no_cycles:
        cycles = zero_volt_cycles(args.build, pathlib.Path(args.out) / "faults_range.fst",
                                  seed=args.seed, design=design)
    path = write_report(rows, args.out, cycles, prov, design)
    print(path.read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
