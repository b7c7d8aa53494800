"""The reduced manipulator against the full one: the fixed bounds it is offered under.

``python -m sim.experiments.reduced_plant`` (``make reduced-plant``) runs both plants on the
same inputs and writes ``build/reports/reduced_plant.md`` (and ``.json``):

- open loop, no noise: 12 V sines (:func:`sim.plant.studies.convergence_voltages`, 48 ms,
  stick-slip reversals) and 12 V steps (square waves into the end stops), at 0, 50 and 200 g
  payload: the largest difference of the true slider positions;
- closed loop, Fig. 9 (three maneuvers, the loop's input delay, sensor noise of the same
  seed) at 0, 50 and 200 g: the largest true-position difference, every maneuver's settling
  time (measured and true positions, section VI) and e_ss;
- Table IV (N trials, default 200) with each plant: mean and largest settling time, side
  by side;
- both plants' cost per ``Plant.step`` (CPU time, same sitting).

The bounds (:data:`BOUNDS`): positions within 3.8 um (the full model's own discretisation
error at 5 substeps, ``python -m sim.plant --convergence``), settling times within one tick,
e_ss within 0.1 um, Table IV mean and max settling within 1 %. The model is offered only
while they hold (the test ``tests/sim/plant/test_reduced.py`` checks the open-loop and Fig. 9
bounds with the float controller on every run of ``make test``).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import sys
import time

import numpy as np

from gen import cli
from gen.config import preset
from gen.model import FloatModel
from sim.experiments import metrics
from sim.experiments.analysis import analyse
from sim.experiments.runner import RTL_BUILD_ROOT, run_experiments
from sim.experiments.specs import table4_specs
from sim.loop import OutputScale, fig9_maneuvers, loop_plant_config, run_loop
from sim.plant import Plant, PlantConfig, convergence_voltages
from sim.runs import run_harness

__all__ = ["BOUNDS", "PAYLOADS_KG", "step_voltages", "open_loop_distance", "fig9_pair",
           "compare_fig9", "step_cost_s", "main"]

#: The bounds of the reduced model against the full one.
BOUNDS = {"position_um": 3.8, "settling_ticks": 1, "ess_um": 0.1, "table4_fraction": 0.01}
#: The payloads the bounds hold at.
PAYLOADS_KG = (0.0, 50e-3, 200e-3)
_MODELS = ("manipulator", "manipulator_reduced")


#: Square-wave periods (s) of the open-loop steps: within the stroke at 12 V (up to 4.9 mm),
#: and long enough to drive the sliders into the +-6 mm end stops.
STEP_PERIODS_S = {"steps": (4.8e-3, 7.2e-3, 9.6e-3), "steps into the stops": (9.6e-3, 14.4e-3,
                                                                               21.6e-3)}


def step_voltages(n_ticks: int, amplitude_volts: float = 12.0, tick_s: float = 48e-6,
                  periods_s=STEP_PERIODS_S["steps"]) -> np.ndarray:
    """+-``amplitude_volts`` square waves of ``periods_s``, one per channel (phases 0, 1/3,
    2/3 of a period)."""
    t_s = np.arange(n_ticks)[:, None] * tick_s
    period_s = np.array(periods_s)[None, :]
    phase = np.array([0.0, 1.0 / 3.0, 2.0 / 3.0])[None, :]
    return amplitude_volts * np.where(((t_s / period_s + phase) % 1.0) < 0.5, 1.0, -1.0)


def _open_loop_trace(model: str, volts: np.ndarray, payload_kg: float,
                     substeps: int = 5) -> np.ndarray:
    plant = Plant(PlantConfig(model=model, noise_counts=0.0, payload_mass_kg=payload_kg,
                              substeps=substeps))
    out = np.empty(volts.shape)
    for k in range(len(volts)):
        plant.step(volts[k])
        out[k] = plant.slider_position_m
    return out


def open_loop_distance(kind: str, payload_kg: float, n_ticks: int = 1000, *,
                       context: bool = True) -> dict:
    """Largest |q_reduced - q_full| (um) over ``n_ticks`` of 12 V ``kind`` ("sines", "steps"
    or "steps into the stops"), the largest |q| (mm) of the full model's run, and (with
    ``context``) the full model's own distance from itself at 6 substeps instead of 5."""
    volts = (convergence_voltages(3, n_ticks, 12.0) if kind == "sines"
             else step_voltages(n_ticks, periods_s=STEP_PERIODS_S[kind]))
    full, reduced = (_open_loop_trace(m, volts, payload_kg) for m in _MODELS)
    out = {"kind": kind, "payload_g": payload_kg * 1e3, "ticks": n_ticks,
           "max_position_diff_um": float(np.abs(full - reduced).max() * 1e6),
           "max_position_mm": float(np.abs(full).max() * 1e3)}
    if context:
        six = _open_loop_trace("manipulator", volts, payload_kg, substeps=6)
        out["full_5_vs_6_substeps_um"] = float(np.abs(full - six).max() * 1e6)
    return out


def fig9_pair(payload_kg: float, controller: str = "float", *, maneuver_ms: float = 100.0,
              lead_ms: float = 5.0, seed: int = 0, models=_MODELS, substeps: int = 5):
    """The Fig. 9 loop on each plant of ``models``: ``(cfg, {model: results})``
    (:func:`sim.loop.run_loop`) with the same controller (``"float"``: the float ADRC;
    ``"rtl"``: the RTL through the native Verilator harness), maneuvers and noise seed."""
    cfg = preset("simulation")
    per = int(round(maneuver_ms * 1e-3 / cfg.period_s))
    lead = int(round(lead_ms * 1e-3 / cfg.period_s))
    maneuvers = fig9_maneuvers(cfg, ticks_per_maneuver=per, lead_ticks=lead)
    n_ticks = maneuvers[-1].start_tick + per
    out = {}
    for model in models:
        plant = Plant(dataclasses.replace(
            loop_plant_config(cfg, model=model, seed=seed, payload_mass_kg=payload_kg),
            substeps=substeps))
        if controller == "rtl":
            out[model] = run_harness(cfg, plant, maneuvers, n_ticks, RTL_BUILD_ROOT,
                                     check=False, log=lambda *a: None)
        else:
            out[model] = run_loop(FloatModel(cfg), plant, maneuvers, n_ticks, OutputScale(),
                                  cfg=cfg)
    return cfg, out


def compare_fig9(cfg, runs: dict) -> dict:
    """The Fig. 9 bounds' quantities of a :func:`fig9_pair` (``runs["manipulator"]`` against
    ``runs["manipulator_reduced"]``, or any other run put in its place)."""
    kw = dict(tick_us=cfg.period_s * 1e6,
              sensor_gain_counts_per_um=cfg.sensor_gain_counts_per_um)
    full, reduced = (runs[m] for m in _MODELS)
    gain = cfg.sensor_gain_counts_per_um
    out = {"max_true_position_diff_um": float(np.abs(full["true"] - reduced["true"]).max()
                                              / gain),
           "trace_sha256": {m: runs[m]["trace_sha256"] for m in _MODELS}}
    tick_ms = cfg.period_s * 1e3
    for which in ("meas", "true"):
        scored = {m: metrics.evaluate_maneuvers(runs[m][which], runs[m]["start_ticks"],
                                                runs[m]["targets_counts"], **kw)
                  for m in _MODELS}
        rows = []
        for f, r in zip(scored["manipulator"], scored["manipulator_reduced"]):
            settle = (None if f["settling_ms"] is None or r["settling_ms"] is None
                      else round((r["settling_ms"] - f["settling_ms"]) / tick_ms))
            ess = [None if a is None or b is None else float(abs(a - b))
                   for a, b in zip(f["ess_um"], r["ess_um"])]
            rows.append({"settling_ms": [f["settling_ms"], r["settling_ms"]],
                         "settling_diff_ticks": settle,
                         "ess_um_full": f["ess_um"], "ess_um_reduced": r["ess_um"],
                         "ess_diff_um": ess})
        out[which] = rows
    return out


def step_cost_s(model: str, n_ticks: int = 3000, repeats: int = 3) -> float:
    """CPU time of one :meth:`Plant.step` (s; the least of ``repeats``), the loop's plant
    (input delay, sensor noise) on 12 V sines."""
    cfg = preset("simulation")
    plant = Plant(loop_plant_config(cfg, model=model))
    volts = convergence_voltages(3, n_ticks, 12.0)
    best = float("inf")
    for _ in range(repeats):
        plant.reset()
        t0 = time.process_time()
        for k in range(n_ticks):
            plant.step(volts[k])
        best = min(best, (time.process_time() - t0) / n_ticks)
    return best


def table4_pair(n: int, log=print) -> dict:
    """Table IV (RTL, N = ``n``) with each plant: its settling statistics, side by side."""
    base = table4_specs(n, controllers=("rtl",))["rtl"]
    specs = {m: dataclasses.replace(base, plant=dataclasses.replace(base.plant, model=m),
                                    name=base.name + ("" if m == "manipulator"
                                                      else "_plant-reduced"))
             for m in _MODELS}
    out_root = pathlib.Path("build") / "experiments" / "chunks"
    out = {}
    for m, spec in specs.items():
        t0 = time.monotonic()
        runs = run_experiments({m: spec}, {m: out_root / spec.name}, build_root=RTL_BUILD_ROOT,
                               log=log)
        res = analyse(spec, runs[m])
        out[m] = {"n": res["n"], "n_settled": res["n_settled"],
                  "settling_ms": res["settling_ms"], "wall_s": time.monotonic() - t0}
    return out


def _check(report: dict) -> list[str]:
    """Every bound the report's figures break (empty: all hold)."""
    bad = []
    for row in report["open_loop"]:
        if not row["max_position_diff_um"] <= BOUNDS["position_um"]:
            bad.append(f"open loop {row['kind']} at {row['payload_g']:g} g: "
                       f"{row['max_position_diff_um']:.3f} um")
    for row in report["fig9"]:
        if not row["max_true_position_diff_um"] <= BOUNDS["position_um"]:
            bad.append(f"Fig. 9 at {row['payload_g']:g} g: true positions "
                       f"{row['max_true_position_diff_um']:.3f} um apart")
        for which in ("meas", "true"):
            for k, m in enumerate(row[which]):
                if m["settling_diff_ticks"] is None or \
                        abs(m["settling_diff_ticks"]) > BOUNDS["settling_ticks"]:
                    bad.append(f"Fig. 9 at {row['payload_g']:g} g, maneuver {k + 1} ({which}): "
                               f"settling {m['settling_ms']} ms")
                if any(e is None or e > BOUNDS["ess_um"] for e in m["ess_diff_um"]):
                    bad.append(f"Fig. 9 at {row['payload_g']:g} g, maneuver {k + 1} ({which}): "
                               f"e_ss differences {m['ess_diff_um']} um")
    t4 = report.get("table4")
    if t4:
        for stat in ("mean", "max"):
            f, r = (t4[m]["settling_ms"][stat] for m in _MODELS)
            if not abs(r - f) <= BOUNDS["table4_fraction"] * f:
                bad.append(f"Table IV {stat} settling {f:.3f} ms (full) vs {r:.3f} ms (reduced)")
    return bad


def _markdown(report: dict) -> str:
    lines = ["# The reduced manipulator plant against the full one", "",
             f"Command: `{report['command']}`. Bounds: positions within "
             f"{BOUNDS['position_um']} um, settling within {BOUNDS['settling_ticks']} tick, "
             f"e_ss within {BOUNDS['ess_um']} um, Table IV mean and max settling within "
             f"{100 * BOUNDS['table4_fraction']:g} %. Verdict: **"
             + ("all bounds hold" if not report["broken"] else "bounds broken") + "**.", ""]
    for b in report["broken"]:
        lines.append(f"- broken: {b}")
    lines += ["", "## Open loop, no noise (largest true-position difference)", "",
              "The last column is the full model against itself at 6 substeps instead of 5: "
              "how far its own discretisation moves the same figure.", "",
              "| input | payload g | ticks | max |q_red - q_full| um | max |q| mm | "
              "full 5 vs 6 substeps um |", "|---|---|---|---|---|---|"]
    for r in report["open_loop"]:
        lines.append(f"| 12 V {r['kind']} | {r['payload_g']:g} | {r['ticks']} | "
                     f"{r['max_position_diff_um']:.3f} | {r['max_position_mm']:.2f} | "
                     f"{r['full_5_vs_6_substeps_um']:.3f} |")
    lines += ["", f"## Fig. 9 closed loop ({report['fig9_controller']}, noise seed 0)", "",
              "| payload g | max true-position diff um | maneuver | settling ms full / "
              "reduced (measured) | diff ticks | settling ms (true) | diff ticks | "
              "max e_ss diff um (measured / true) |", "|---|---|---|---|---|---|---|---|"]
    for r in report["fig9"]:
        for k, (m, t) in enumerate(zip(r["meas"], r["true"])):
            def f(x):
                return "-" if x is None else f"{x:.3f}"
            me = max((e for e in m["ess_diff_um"] if e is not None), default=None)
            te = max((e for e in t["ess_diff_um"] if e is not None), default=None)
            lines.append(
                f"| {r['payload_g']:g} | {r['max_true_position_diff_um']:.3f} | {k + 1} | "
                f"{f(m['settling_ms'][0])} / {f(m['settling_ms'][1])} | "
                f"{m['settling_diff_ticks']} | {f(t['settling_ms'][0])} / "
                f"{f(t['settling_ms'][1])} | {t['settling_diff_ticks']} | "
                f"{f(me)} / {f(te)} |")
    lines += ["", "Context, the full model at 6 substeps against itself at 5 (same comparison):",
              "", "| payload g | max true-position diff um | settling diff ticks | "
              "max e_ss diff um (measured) |", "|---|---|---|---|"]
    for r in report["fig9"]:
        c = r["full_5_vs_6_substeps"]
        lines.append(f"| {r['payload_g']:g} | {c['max_true_position_diff_um']:.3f} | "
                     f"{c['settling_diff_ticks']} | {c['max_ess_diff_um']:.3f} |")
    t4 = report.get("table4")
    if t4:
        lines += ["", f"## Table IV, RTL, N = {t4['manipulator']['n']}", "",
                  "| plant | settled | mean settling ms | max settling ms | wall s |",
                  "|---|---|---|---|---|"]
        for m in _MODELS:
            s = t4[m]
            lines.append(f"| {m} | {s['n_settled']} | {s['settling_ms']['mean']:.4f} | "
                         f"{s['settling_ms']['max']:.4f} | {s['wall_s']:.1f} |")
    c = report["cost_us"]
    lines += ["", "## Cost per Plant.step (CPU time, least of 3 x 3,000 ticks, same sitting)",
              "", "| plant | us per tick |", "|---|---|"]
    lines += [f"| {m} | {c[m]:.1f} |" for m in _MODELS]
    lines += ["", "CPU times on a shared, loaded 2-core machine: a ratio, not an absolute."]
    return "\n".join(lines) + "\n"


def build_parser():
    ap = cli.Parser(prog="python -m sim.experiments.reduced_plant",
                    description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=cli.output_file(".md"), default="build/reports/reduced_plant.md")
    ap.add_argument("--n", type=cli.int_range(0, 100_000, note=(
        "Table IV trials per plant, 0 skips it; the paper's table has 200, a bound against a "
        "typo starting a days-long run")), default=200)
    ap.add_argument("--controller", type=cli.choice("rtl", "float"), default="rtl",
                    help="Fig. 9's controller (default the RTL through the Verilator harness)")
    return ap


def main(argv=None) -> int:
    return cli.run(build_parser(), lambda args: _main(args, argv), argv)


def _main(args, argv):
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    report = {"command": "python -m sim.experiments.reduced_plant "
                         + " ".join(argv if argv is not None else sys.argv[1:]),
              "bounds": BOUNDS, "open_loop": [], "fig9": []}
    for payload in PAYLOADS_KG:
        for kind in ("sines", *STEP_PERIODS_S):
            report["open_loop"].append(open_loop_distance(kind, payload))
            print(f"  open loop {kind} at {payload * 1e3:g} g: "
                  f"{report['open_loop'][-1]['max_position_diff_um']:.3f} um")
    report["fig9_controller"] = ("RTL, native Verilator harness" if args.controller == "rtl"
                                 else "float ADRC")
    for payload in PAYLOADS_KG:
        cfg, runs = fig9_pair(payload, args.controller)
        row = {"payload_g": payload * 1e3, **compare_fig9(cfg, runs)}
        # Context: the full model against itself at 6 substeps, the same comparison.
        _, six = fig9_pair(payload, args.controller, models=("manipulator",), substeps=6)
        ctx = compare_fig9(cfg, {"manipulator": runs["manipulator"],
                                 "manipulator_reduced": six["manipulator"]})
        row["full_5_vs_6_substeps"] = {
            "max_true_position_diff_um": ctx["max_true_position_diff_um"],
            "settling_diff_ticks": [m["settling_diff_ticks"] for m in ctx["meas"]],
            "max_ess_diff_um": max(e for m in ctx["meas"] for e in m["ess_diff_um"]
                                   if e is not None)}
        report["fig9"].append(row)
        print(f"  Fig. 9 at {payload * 1e3:g} g: {row['max_true_position_diff_um']:.3f} um, "
              f"settling diffs {[m['settling_diff_ticks'] for m in row['meas']]} ticks")
    if args.n:
        report["table4"] = table4_pair(args.n)
    report["cost_us"] = {m: step_cost_s(m) * 1e6 for m in _MODELS}
    report["broken"] = _check(report)
    out.write_text(_markdown(report))
    out.with_suffix(".json").write_text(json.dumps(report, indent=2))
    print(f"wrote {out} ({'all bounds hold' if not report['broken'] else 'bounds broken'})")
    for b in report["broken"]:
        print(f"  broken: {b}")
    return 1 if report["broken"] else 0


if __name__ == "__main__":
    sys.exit(main())
