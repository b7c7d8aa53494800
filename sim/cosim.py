"""Closed-loop co-simulation of the generated RTL with the MuJoCo manipulator (``make cosim``).

``python -m sim.cosim --sim verilator|icarus --out build/cosim`` runs the paper's Fig. 9 scenario
(three consecutive maneuvers, one actuator against the other two, Table III simulation tuning,
true 2,400-cycle tick) with the RTL in the loop, then the float ADRC (:class:`gen.model.FloatModel`)
on the same plant and noise seed, and writes to ``--out``:

- ``summary.json``: simulator, maneuvers (targets, settling time and steady-state error as in the
  paper's section VI, on the measured and on the true slider position), RTL vs float
  differences, loop-closure violation, RTL vs IntModel mismatches, ``sim_s``, ``wall_s``, ``rtf``;
- ``trace.csv``: one row per tick (see :func:`write_trace_csv` for the columns and units);
- ``fig9.png``: Fig. 9 (a)-(d), the tracking error with the +-30 um band and RTL - float, and
  each panel alone (``fig9_position.png``, ``fig9_error.png``, ``fig9_velocity.png``,
  ``fig9_disturbance.png``, ``fig9_voltage.png``, ``fig9_rtl_minus_float.png``);
- ``rtl_window.fst``: the RTL's internal signals over a window of ticks around the first
  maneuver's start (``--fst-ticks``; the whole run would be ~1 GB), and ``rtl_window.gtkw``,
  the GTKWave view of it: the controller per channel in its fixed-point scaling
  (:mod:`sim.rtl.waves`).

How the simulators run (time mapping in :mod:`sim.loop`):

- ``verilator``: the native harness of :mod:`sim.rtl.harness` (clock in C++, Python once per tick)
  on the bare core, its ticks strobed back to back (latency + 1 cycles each; the outputs do not
  depend on the tick spacing), the plant in process or behind the socket bridge
  (``--transport socket``).
- ``icarus``: cocotb with the HDL clock (:mod:`sim.cosim_tb`). Icarus runs this core at
  only thousands of cycles/s here (docs/measurements.md), so at the true
  2,400 cycles per tick the scenario would take hours. Its default tick is therefore the
  shortest the standalone top accepts plus two (latency + 4 cycles, about 5 min): the core's
  outputs do not depend on the divider (the tests check that such a run is bit-identical to the
  harness at 2,400 and strobed), only the HDL time per tick does. ``--tick-divider 2400``
  forces the true tick. Icarus writes no FST here.

Every RTL tick is also checked against the bit-exact :class:`gen.model.IntModel`: by default
replayed on the recorded sensors and starts in a second process while the float run goes on
(:func:`sim.loop.replay_check`, the same check as a shadow in the loop, off the loop's time),
``--check inline`` in the loop on every tick, ``--check none`` (``--no-check``) not at all;
``summary.json`` says which (``intmodel_check``).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import csv
import dataclasses
import json
import multiprocessing
import pathlib
import sys
import time

import numpy as np

from gen import cli, design_file
from gen.config import preset
from gen.design import derive
from gen.model import OUTPUT_KEYS
from gen.progress import Progress
from gen.schedule import latency_cycles_for
from sim.experiments import metrics
from sim.loop import controller_latency_s, default_maneuvers, read_maneuvers
from sim.plant import (
    CENTRE_COUNTS,
    PlantConfig,
    add_plant_arguments,
    apply_plant_options,
    plant_options,
)
from sim.rtl import CORE_HARNESS_SCOPE, core_groups, write_gtkw
from sim.runs import make_plant, replay_intmodel, run_cocotb_loop, run_float, run_harness

#: Icarus's default HDL tick: the core's latency + 4 cycles (AdrcCore needs >= + 2; the
#: start pulse and sensor set-up take the other two after each valid).
_ICARUS_DEFAULT_DIVIDER = latency_cycles_for(preset("simulation")) + 4

#: Longest run the command line takes, in ticks: 100 s of plant time (Fig. 9's run is 0.3 s),
#: a bound against a typo starting a run of days; a longer one is a script of its own.
MAX_RUN_TICKS = 2_100_000

__all__ = ["score", "write_trace_csv", "plot_fig9", "build_parser", "main", "MAX_RUN_TICKS"]

# --- scoring -------------------------------------------------------------------------------


def score(res, cfg):
    """Section-VI metrics on the measured and the true slider positions."""
    kw = dict(tick_us=cfg.period_s * 1e6, sensor_gain_counts_per_um=cfg.sensor_gain_counts_per_um)
    measured = metrics.evaluate_maneuvers(res["meas"], res["start_ticks"], res["targets_counts"],
                                          **kw)
    true = metrics.evaluate_maneuvers(res["true"], res["start_ticks"], res["targets_counts"], **kw)
    return measured, true


def _maneuver_summary(measured, true):
    out = []
    for m, t in zip(measured, true):
        out.append({"targets_counts": [int(x) for x in m["targets_counts"]],
                    "start_tick": m["start_tick"],
                    "settled": m["settled"], "settling_ms": m["settling_ms"],
                    "channel_settling_ms": m["channel_settling_ms"], "ess_um": m["ess_um"],
                    "true_settled": t["settled"], "true_settling_ms": t["settling_ms"],
                    "true_channel_settling_ms": t["channel_settling_ms"],
                    "true_ess_um": t["ess_um"]})
    return out


def compare_runs(rtl, flt, rtl_score, flt_score, gain_counts_per_um):
    """Largest position differences (um) and settling-time differences, RTL vs float."""
    def settle(s):
        return [m["settling_ms"] for m in s]
    d_settle = [None if a is None or b is None else a - b
                for a, b in zip(settle(rtl_score[0]), settle(flt_score[0]))]
    d_true = [None if a is None or b is None else a - b
              for a, b in zip(settle(rtl_score[1]), settle(flt_score[1]))]
    return {
        "max_true_position_diff_um": float(np.abs(rtl["true"] - flt["true"]).max()
                                           / gain_counts_per_um),
        "max_measured_position_diff_um": float(np.abs(rtl["meas"] - flt["meas"]).max()
                                               / gain_counts_per_um),
        "max_voltage_diff_volts": float(np.abs(rtl["u"] - flt["u"]).max()),
        "settling_ms_rtl_minus_float": d_settle,
        "true_settling_ms_rtl_minus_float": d_true,
        "float_maneuvers": _maneuver_summary(*flt_score),
    }


# --- outputs -------------------------------------------------------------------------------


def write_trace_csv(res, cfg, path):
    """One row per tick: ``time_s``, then per channel i ``ref_i_counts``, ``meas_i_counts``
    (sensor reading the controller sampled), ``true_i_counts`` (true slider, no lag or noise),
    ``z1_i_counts``, ``z2_i_counts_per_tick``, ``z3_i_counts_per_tick2``, ``u_i_volts``."""
    n = res["meas"].shape[1]
    cols = ["time_s"]
    for i in range(n):
        cols += [f"ref_{i}_counts", f"meas_{i}_counts", f"true_{i}_counts", f"z1_{i}_counts",
                 f"z2_{i}_counts_per_tick", f"z3_{i}_counts_per_tick2", f"u_{i}_volts"]
    t = np.arange(res["ticks"]) * cfg.period_s
    parts = [t[:, None]]
    for i in range(n):
        parts += [res[k][:, i:i + 1] for k in ("ref", "meas", "true", "z1", "z2", "z3", "u")]
    table = np.hstack(parts)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for row in table:
            w.writerow([f"{x:.9g}" for x in row])


def _fig9_panels(cfg, with_float):
    """What each Fig. 9 panel draws: file stem, title, y label, the series of channel i of a run
    (in the label's units) and the reference (or None); with the float run, a last panel of
    RTL - float on the true position (the two overlap at the other panels' scales)."""
    T = cfg.period_s
    counts_per_mm = cfg.sensor_gain_counts_per_um * 1000.0
    counts_per_um = cfg.sensor_gain_counts_per_um

    def pos_mm(r, i):
        return (r["true"][:, i] - CENTRE_COUNTS) / counts_per_mm

    def ref_mm(r, i):
        return (r["ref"][:, i] - CENTRE_COUNTS) / counts_per_mm

    def error_um(r, i):
        return (r["true"][:, i] - r["ref"][:, i]) / counts_per_um

    panels = [
        ("position", "Fig. 9(a) slider position: true (solid), profile reference (thin grey)",
         "position (mm)", pos_mm, ref_mm),
        ("error", f"Tracking error, true - reference, with the +-{metrics.DEFAULT_BAND_UM:g} um "
                  "settling band", "error (um)", error_um, None),
        ("velocity", "Fig. 9(b) estimated velocity z2", "z2 (mm/s)",
         lambda r, i: r["z2"][:, i] / counts_per_mm / T, None),
        ("disturbance", "Fig. 9(c) estimated disturbance z3", "z3 (m/s^2)",
         lambda r, i: r["z3"][:, i] / counts_per_mm / T ** 2 / 1e3, None),
        ("voltage", "Fig. 9(d) control voltage u", "u (V)", lambda r, i: r["u"][:, i], None),
    ]
    if with_float:
        panels.append(("rtl_minus_float", "RTL - float ADRC, true slider position",
                       "difference (um)", lambda pair, i: (pair[0]["true"][:, i]
                                                           - pair[1]["true"][:, i]) / counts_per_um,
                       None))
    return panels


def _draw_fig9_panel(ax, panel, res, float_res, t_ms, start_ms):
    """One panel: RTL solid in each actuator's colour, float dashed black on top, the reference
    thin grey; the tracking-error panel shades the settling band and clips to a few band widths
    (the error during a move can reach millimetres, the band is tens of micrometres)."""
    name, title, ylabel, series, reference = panel
    colors = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")
    for i in range(res["meas"].shape[1]):
        c = colors[i % len(colors)]
        if name == "rtl_minus_float":
            ax.plot(t_ms, series((res, float_res), i), color=c, lw=0.8, label=f"actuator {i + 1}")
            continue
        if reference is not None:
            ax.plot(t_ms, reference(res, i), color="0.55", lw=0.6,
                    label="reference" if i == 0 else None)
        ax.plot(t_ms, series(res, i), color=c, lw=1.0, label=f"actuator {i + 1}, RTL")
        if float_res is not None and name in ("position", "error"):
            ax.plot(t_ms, series(float_res, i), color="k", lw=0.5, ls=(0, (4, 3)),
                    label="float ADRC" if i == 0 else None)
    if name == "error":
        band = metrics.DEFAULT_BAND_UM
        ax.axhspan(-band, band, color="tab:green", alpha=0.12, lw=0,
                   label=f"+-{band:g} um band")
        ax.set_ylim(-5 * band, 5 * band)
        ylabel += f", clipped at +-{5 * band:g}"
    for s in start_ms:
        ax.axvline(s, color="grey", lw=0.5)
    ax.set_title(title, fontsize=9)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=3, loc="best")


def plot_fig9(res, cfg, out_dir, float_res=None):
    """Fig. 9 (a)-(d) and the tracking error, RTL against the float ADRC on the same plant.

    Writes ``fig9.png`` (every panel on one time axis) and one file per panel
    (``fig9_position.png``, ``fig9_error.png``, ``fig9_velocity.png``,
    ``fig9_disturbance.png``, ``fig9_voltage.png`` and, with ``float_res``,
    ``fig9_rtl_minus_float.png``); returns their paths. Vertical lines mark the maneuvers'
    starts.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    T = cfg.period_s
    t_ms = np.arange(res["ticks"]) * T * 1e3
    start_ms = [s * T * 1e3 for s in res["start_ticks"]]
    panels = _fig9_panels(cfg, float_res is not None)
    out_dir = pathlib.Path(out_dir)
    against = " against the float ADRC" if float_res is not None else ""
    fig, axes = plt.subplots(len(panels), 1, figsize=(9, 2.5 * len(panels)), sharex=True)
    for ax, panel in zip(axes, panels):
        _draw_fig9_panel(ax, panel, res, float_res, t_ms, start_ms)
    axes[-1].set_xlabel("time (ms)")
    fig.suptitle(f"Fig. 9 scenario, RTL in the loop{against}")
    fig.tight_layout(rect=(0, 0, 1, 0.99))
    paths = [out_dir / "fig9.png"]
    fig.savefig(paths[0], dpi=100)
    plt.close(fig)
    for panel in panels:
        fig, ax = plt.subplots(figsize=(9, 4))
        _draw_fig9_panel(ax, panel, res, float_res, t_ms, start_ms)
        ax.set_xlabel("time (ms)")
        fig.tight_layout()
        paths.append(out_dir / f"fig9_{panel[0]}.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths


def _progress(label, tick_s):
    """A loop's progress callback ``(k, n, loop)`` reporting through :class:`Progress`."""
    box = {}

    def show(k, n, loop=None):
        bar = box.get("bar")
        if bar is None:
            bar = box["bar"] = Progress(f"  {label}", n, unit="tick", extra=lambda done, wall: (
                f"RTF {done * tick_s / max(wall, 1e-9):.3f}"))
        bar.set(k)
        if k >= n:
            bar.close()
    return show


def _check_run(args, maneuvers, n_ticks, cfg):
    """The checks across options, before anything is built: the maneuvers' timing, the run's
    length, the FST window, the tick divider (:class:`gen.cli.UsageError` naming the options)."""
    given = f"--maneuvers {args.maneuvers}" if args.maneuvers else (
        f"--lead-ms {args.lead_ms:g} --maneuver-ms {args.maneuver_ms:g}")
    starts = [m.start_tick for m in maneuvers]
    if any(b <= a for a, b in zip(starts, starts[1:])):
        raise cli.UsageError(f"{given}: the maneuvers start at ticks {starts}: allowed "
                             f"increasing start ticks")
    if not 0 < starts[0] or not starts[-1] < n_ticks:
        raise cli.UsageError(f"{given}: the maneuvers start at ticks {starts}, allowed 1 <= "
                             f"start < {n_ticks} (the run's length)")
    if n_ticks > MAX_RUN_TICKS:
        raise cli.UsageError(f"{given}: the run would take {n_ticks} ticks "
                             f"({n_ticks * cfg.period_s:g} s of plant time): allowed ticks <= "
                             f"{MAX_RUN_TICKS} (100 s; a longer run is a script of its own)")
    fst_first = max(0, starts[0] - 20)
    if args.sim == "verilator" and fst_first + args.fst_ticks > n_ticks:
        raise cli.UsageError(f"--fst-ticks {args.fst_ticks}: the window from tick {fst_first} "
                             f"would end after the run's {n_ticks} ticks: allowed fst_ticks <= "
                             f"{n_ticks - fst_first}")
    if args.sim == "verilator" and args.tick_divider not in (None, cfg.tick_cycles):
        raise cli.UsageError(f"--tick-divider {args.tick_divider}: it is for --sim icarus; the "
                             f"Verilator harness runs the true tick")
    least = latency_cycles_for(cfg) + 2
    if args.tick_divider is not None and args.tick_divider < least:
        raise cli.UsageError(f"--tick-divider {args.tick_divider}: tick_divider = "
                             f"{args.tick_divider} is out of range: allowed tick_divider >= "
                             f"{least} (the core's latency + 2)")


def _run_with_progress(fn, progress_path, tick_s, poll_s=2.0):
    """Run ``fn`` in a thread; meanwhile print the progress the cocotb module writes.

    ``tick_s`` (the control period) converts ticks to simulated time for the real-time factor.
    """
    import threading
    progress_path = pathlib.Path(progress_path)
    if progress_path.exists():
        progress_path.unlink()
    box = {}

    def target():
        try:
            box["result"] = fn()
        except BaseException as error:  # re-raised in the caller's thread
            box["error"] = error
    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    show = _progress("RTL (cocotb)", tick_s)
    while thread.is_alive():
        thread.join(poll_s)
        try:
            k, n, _ = progress_path.read_text().split()
            show(int(k), int(n))
        except (OSError, ValueError):
            pass
    if "error" in box:
        raise box["error"]
    return box["result"]


def build_parser():
    tick_ms = preset("simulation").period_s * 1e3
    ap = cli.Parser(prog="python -m sim.cosim", description=__doc__.splitlines()[0])
    design_file.add_design_arguments(ap, default_preset="simulation")
    ap.add_argument("--sim", type=cli.choice("verilator", "icarus"), default="verilator",
                    help="the RTL simulator")
    ap.add_argument("--out", default="build/cosim", type=cli.output_dir())
    ap.add_argument("--transport", type=cli.choice("inproc", "socket"), default="inproc",
                    help="the plant in this process or behind the socket bridge")
    ap.add_argument("--maneuver-ms", type=cli.real_range(tick_ms, 10e3, note=(
        "at least one tick; at most 10 s, against typos: Fig. 9's are 100 ms")), default=100.0,
                    help="time from one maneuver's start to the next")
    ap.add_argument("--lead-ms", type=cli.real_range(tick_ms, 1e3, note=(
        "the first maneuver starts at tick 1 or later")), default=5.0,
                    help="rest before the first maneuver")
    ap.add_argument("--seed", type=cli.int_range(0, 2**63 - 1), default=0,
                    help="sensor noise seed")
    ap.add_argument("--fst-ticks", type=cli.int_range(0, 100_000, note=(
        "a window of the run: the whole run's FST would be about 1 GB")), default=120,
                    help="ticks of FST waveform, from 20 ticks before the first start (0: none)")
    ap.add_argument("--tick-divider", type=cli.int_range(2, 1 << 24, note=(
        "at least the core's latency + 2")), default=None,
                    help="icarus only: HDL clock cycles per tick (default 84, the shortest the "
                         "core accepts; the Verilator harness always runs the true 2400)")
    ap.add_argument("--overlap", action="store_true",
                    help="verilator: clock the idle cycles while the plant steps (a thread)")
    ap.add_argument("--loop", type=cli.choice("native", "python"), default="native",
                    help="verilator: the loop's ticks in native code (sim.native, the same "
                         "trace; the Python loop where it cannot run, which the run says) or "
                         "in Python; --overlap and --transport socket run the Python loop")
    ap.add_argument("--reduced-plant", action="store_true",
                    help="internal, not for results: the reduced manipulator model "
                         "(sim.plant.reduced), which is outside its bounds against the full "
                         "model (docs/reduced_plant.md)")
    ap.add_argument("--check", type=cli.choice("process", "inline", "none"), default="process",
                    help="verilator: the RTL vs IntModel check on every tick, replayed on the "
                         "recorded sensors in a second process beside the float run "
                         "(default), in the loop on every tick, or none")
    ap.add_argument("--no-check", action="store_true", help="same as --check none")
    ap.add_argument("--maneuvers", default=None, metavar="FILE",
                    type=cli.existing_file(".json", json_file=True),
                    help="maneuvers from a JSON file (sim.loop.read_maneuvers) instead of "
                         "the design's default set (sim.loop.default_maneuvers: Fig. 9's for 3 "
                         "channels, else 1 mm up, back, 1 mm down); entries without start_ms "
                         "follow --maneuver-ms apart")
    add_plant_arguments(ap)
    return ap


def main(argv=None):
    return cli.run(build_parser(), _main, argv, with_provenance=True)


def _main(args, prov):
    check = "none" if args.no_check else args.check
    if args.sim == "icarus" and check == "process":
        check = "inline"     # cocotb checks in its own loop (sim/cosim_tb.py)
    out = pathlib.Path(args.out)
    design = design_file.resolve_design(args)
    cfg, core = design.controller, design.core
    if args.sim == "icarus" and core.changes():
        raise cli.UsageError(f"--sim icarus: the cocotb bench builds the default core; "
                             f"{design.source} has [core] {core.changes()}: use --sim verilator")
    T = cfg.period_s
    per = int(round(args.maneuver_ms * 1e-3 / T))
    lead = int(round(args.lead_ms * 1e-3 / T))
    if args.maneuvers:
        with cli.usage_errors(f"--maneuvers {args.maneuvers}"):
            maneuvers = read_maneuvers(args.maneuvers, channels=cfg.channels,
                                       sensor_gain_counts_per_um=cfg.sensor_gain_counts_per_um,
                                       tick_s=T, lead_ticks=lead, spacing_ticks=per)
    else:
        maneuvers = default_maneuvers(cfg, ticks_per_maneuver=per, lead_ticks=lead)
    latency = latency_cycles_for(cfg, core.read_ports, design_file.pipeline_named(core.pipeline))
    with cli.usage_errors(f"--design {design.source}"):     # its own MJCF checks
        plant_cfg = PlantConfig.for_design(
            design, input_delay_s=controller_latency_s(cfg, latency), seed=args.seed)
    with cli.usage_errors(None):        # its messages start with the option
        plant_cfg = apply_plant_options(plant_cfg, plant_options(args))
    if args.reduced_plant:
        if plant_cfg.model != "manipulator":
            raise cli.UsageError(f"--reduced-plant: it replaces the manipulator model; this "
                                 f"design's plant is {plant_cfg.model!r}")
        plant_cfg = dataclasses.replace(plant_cfg, model="manipulator_reduced")
    n_ticks = maneuvers[-1].start_tick + per
    _check_run(args, maneuvers, n_ticks, cfg)
    if args.reduced_plant:
        print("cosim: WARNING: plant = the reduced manipulator model, which is outside its "
              "bounds against the full model (docs/reduced_plant.md): not for results")
    out.mkdir(parents=True, exist_ok=True)
    print(f"cosim: {args.sim}, {len(maneuvers)} maneuvers, {n_ticks} ticks "
          f"({n_ticks * T:.3f} s of plant time), plant {args.transport}")
    for m in maneuvers:
        print(f"  maneuver at tick {m.start_tick}: targets {list(m.targets_counts)} counts")

    t0 = time.monotonic()
    fst_path = None
    if args.sim == "verilator":
        fst_first = max(0, maneuvers[0].start_tick - 20)
        fst_span = (fst_first, min(n_ticks, fst_first + args.fst_ticks))
        fst_path = out / "rtl_window.fst" if args.fst_ticks > 0 else None
        plant, close = make_plant(plant_cfg, args.transport)
        try:
            rtl = run_harness(cfg, plant, maneuvers, n_ticks, out / "build",
                              check=check == "inline", overlap=args.overlap,
                              progress=_progress("RTL", T), pgo=True, core=core,
                              native=args.loop == "native")
            loop_violation_m = getattr(plant, "loop_violation_m", None)
        finally:
            close()
        divider = rtl["tick_divider"]
        if fst_path is not None:
            # The waveform comes from a second, short run of the traced build over the same
            # plant and seed (tracing the whole run would cost speed and ~1 GB); the run is
            # deterministic, so its ticks must equal the main run's, which is checked.
            print(f"  FST of ticks {fst_span[0]}..{fst_span[1]} (traced build, rerun) ...")
            plant, close = make_plant(plant_cfg, args.transport)
            try:
                early = [m for m in maneuvers if m.start_tick < fst_span[1]]
                again = run_harness(cfg, plant, early, fst_span[1], out / "build",
                                    check=False, fst_path=fst_path, fst_ticks=fst_span,
                                    core=core)
            finally:
                close()
            for key in ("u", "ref", "z1", "z2", "z3", "meas"):
                if not np.array_equal(again[key], rtl[key][:fst_span[1]]):
                    raise RuntimeError(f"the traced rerun differs from the main run in {key}")
            write_gtkw(fst_path, core_groups(derive(cfg), CORE_HARNESS_SCOPE))
    else:
        divider = args.tick_divider or _ICARUS_DEFAULT_DIVIDER
        eta = n_ticks * (0.02 + divider / 3e3)
        print(f"  icarus under cocotb, {divider} cycles per tick: roughly {eta / 60:.0f} min "
              f"(measured ~3k cycles/s plus ~20 ms per tick of Python here)")
        info = _run_with_progress(
            lambda: run_cocotb_loop("icarus", cfg, plant_cfg, args.transport, maneuvers,
                                    n_ticks, out / "build" / "icarus", tick_divider=divider,
                                    check=check == "inline"),
            out / "build" / "icarus" / "progress.txt", T)
        if not info.get("ok"):
            print(f"FAIL: {info.get('error')}", file=sys.stderr)
            return 1
        rec = np.load(out / "build" / "icarus" / "record.npz")
        rtl = {**{k: rec[k] for k in rec.files}, **info}
        loop_violation_m = info.get("loop_violation_m")
    # The loop's own wall time: the Verilator build (cached) and plant start-up are not in it.
    wall_rtl = float(rtl["wall_s"])

    with contextlib.ExitStack() as stack:
        replay = None
        if check == "process":
            print("  IntModel check of every RTL tick: replayed in a second process ...")
            pool = stack.enter_context(concurrent.futures.ProcessPoolExecutor(
                1, mp_context=multiprocessing.get_context("spawn")))
            replay = pool.submit(replay_intmodel, cfg, {
                k: rtl[k] for k in ("meas", "moving", "start_ticks", "targets_counts",
                                    *OUTPUT_KEYS)})
        print("  float ADRC on the same plant and noise seed ...")
        plant, close = make_plant(plant_cfg, "inproc")
        try:
            flt = run_float(cfg, plant, maneuvers, n_ticks, progress=_progress("float", T))
        finally:
            close()
        if replay is not None:
            checked = replay.result()
            rtl["mismatches"] = checked["mismatches"]
            rtl["first_mismatches"] = checked["first_mismatches"]

    rtl_score, flt_score = score(rtl, cfg), score(flt, cfg)
    sim_s = n_ticks * T
    summary = {
        "simulator": args.sim,
        "harness": "native Verilator C++ harness (sim/rtl/harness.py)" if args.sim == "verilator"
        else "cocotb, HDL clock",
        "transport": args.transport,
        "loop": rtl.get("loop", "cocotb"),
        "reduced_plant_outside_bounds": bool(args.reduced_plant),
        "preset": cfg.name,
        "design": design.describe(),
        "tick_divider_cycles": divider,
        "clock_hz": cfg.clock_hz,
        "plant": dataclasses.asdict(plant_cfg),
        "maneuvers": _maneuver_summary(*rtl_score),
        "rtl_vs_float": compare_runs(rtl, flt, rtl_score, flt_score,
                                     cfg.sensor_gain_counts_per_um),
        "rtl_vs_intmodel_mismatches": None if check == "none" else int(rtl["mismatches"]),
        "intmodel_check": {
            "process": "every tick, replayed on the recorded sensors and starts in a second "
                       "process after the loop (not in wall_s)",
            "inline": "every tick, in the loop (in wall_s)",
            "none": "not checked"}[check],
        "loop_violation_um": None if loop_violation_m is None else loop_violation_m * 1e6,
        "sim_s": sim_s,
        "wall_s": wall_rtl,
        "rtf_note": ("wall_s is the closed loop only (no build, no FST rerun)"
                     + ("; it includes the per-tick IntModel check" if check == "inline"
                        else "") + ("" if args.sim == "verilator" else "; and cocotb")
                     + "; make bench measures the loop alone"),
        "rtf": sim_s / wall_rtl,
        "cpu_s": rtl.get("cpu_s"),
        "rtf_cpu": sim_s / rtl["cpu_s"] if rtl.get("cpu_s") else None,
        "wall_s_total": time.monotonic() - t0,
        "fst": str(fst_path) if fst_path else None,
        "fst_ticks": list(fst_span) if fst_path else None,
        "trace_sha256": rtl["trace_sha256"],
        "provenance": prov,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    write_trace_csv(rtl, cfg, out / "trace.csv")
    plot_fig9(rtl, cfg, out, float_res=flt)
    for k, m in enumerate(summary["maneuvers"]):
        ess = ", ".join("-" if e is None else f"{e:.2f}" for e in m["ess_um"])
        tess = ", ".join("-" if e is None else f"{e:.2f}" for e in m["true_ess_um"])
        print(f"  maneuver {k + 1}: settling {m['settling_ms']} ms (true {m['true_settling_ms']}),"
              f" ess [{ess}] um (true [{tess}])")
    d = summary["rtl_vs_float"]
    print(f"  RTL vs float: max true position diff {d['max_true_position_diff_um']:.2f} um, "
          f"settling diff {d['settling_ms_rtl_minus_float']} ms")
    rtf_cpu = "" if summary["rtf_cpu"] is None else f" (CPU {summary['rtf_cpu']:.3f})"
    print(f"  loop: {summary['loop']}; loop violation {summary['loop_violation_um']} um, "
          f"RTF {summary['rtf']:.3f}{rtf_cpu}, "
          f"RTL vs IntModel mismatches {summary['rtl_vs_intmodel_mismatches']}")
    print(f"wrote {out}/summary.json, trace.csv, fig9_*.png"
          + (f", {fst_path.name}, {fst_path.with_suffix('.gtkw').name}" if fst_path else ""))
    bad = [k for k, m in enumerate(summary["maneuvers"]) if not m["settled"]]
    if summary["rtl_vs_intmodel_mismatches"]:
        print("FAIL: the RTL differs from the integer model", file=sys.stderr)
        return 1
    if bad:
        print(f"FAIL: maneuvers {[b + 1 for b in bad]} did not settle", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
