"""``make report``: quantisation error of the fixed-point core, measured against the double model.

Writes ``build/reports/accuracy.md``, ``accuracy.json`` and PNG plots:

* the analogue of the paper's Fig. 6: for displacements over the whole 16-bit range, the largest
  error of the fixed-point reference position (% of the displacement) and velocity (% of the peak
  velocity 2D/tf) against the exact cycloid with the same tf, over the whole maneuver;
* the analogue of Fig. 7(b): error of the piecewise-linear fixed-point fal() against the double
  fal() over [0, x_max] for the configured position and velocity fal() and for the paper's own
  example (alpha = 0.75, delta = 100);
* the control output: the largest |u_int - u_float| (volts) of the integer and double models fed
  the same sensor sequences (the toy closed loop and the random sequences of the equality tests),
  since the RTL equals the integer model bit for bit, this is the RTL's quantisation error.
"""

import json
import pathlib
import sys

import numpy as np

from . import cli, design_file, tables
from .design import derive
from .model import EquationModel, FloatModel, IntModel
from .stimulus import make_stimulus

__all__ = ["profile_errors", "fal_errors", "u_errors", "build_parser", "main"]


def profile_errors(cfg, displacements):
    """Largest position (% of D) and velocity (% of peak) error per displacement."""
    d = derive(cfg)
    F = cfg.state_frac_bits
    rows = []
    for D in displacements:
        y0 = 0 if D > 0 else cfg.sensor_max_counts
        target = y0 + D
        ys = [y0] * cfg.channels
        im, fm = IntModel(cfg, d), FloatModel(cfg, d)
        im.tick(ys), fm.tick(ys)
        im.request_start([target] * cfg.channels), fm.request_start([target] * cfg.channels)
        im.tick(ys), fm.tick(ys)
        tf = fm.tf_ticks
        v_peak = 2 * abs(D) / tf
        ep = ev = 0.0
        while True:
            ep = max(ep, abs(im.p[0] / 2 ** F - fm.p[0]))
            ev = max(ev, abs(im.v[0] / 2 ** F - fm.v[0]))
            if not (im.moving or fm.moving):
                break
            im.tick(ys), fm.tick(ys)
        rows.append({"displacement_counts": int(D), "tf_ticks": tf,
                     "pos_err_pct": 100 * ep / abs(D), "vel_err_pct": 100 * ev / v_peak,
                     "end_exact": im.p[0] >> F == target})
    return rows


def fal_errors(cfg, alpha, delta, x_max, points=4000):
    """(e, fixed fal, double fal) over [0, 1.05 x_max] for one fal() ROM."""
    c = cfg.replace(alpha_p=alpha, delta_p=delta, fal_p_xmax_counts=x_max)
    d = derive(c)
    rom = d.fal_p
    m = EquationModel(c, d)         # its _fal() is the core's fal(), one function
    F = c.state_frac_bits
    e = np.linspace(0, 1.05 * x_max, points)
    fx = np.array([m._fal(rom, int(round(x * 2 ** F))) / 2 ** rom.out_fmt.frac_bits
                   for x in e])
    fd = tables.fal(np.minimum(e, x_max), alpha, delta)
    return e, fx, fd


def u_errors(cfg, ticks=20000):
    """Largest |u_int - u_float| over the equality stimuli (model level)."""
    out = {}
    d = derive(cfg)
    scale = 2.0 ** -cfg.u_frac_bits
    for mode, seed in (("loop", 12), ("random", 11)):
        im, fm = IntModel(cfg, d), FloatModel(cfg, d)
        stim = make_stimulus(mode, cfg, seed)
        next(stim)
        outputs = None
        worst = 0.0
        unsat = []
        for _ in range(ticks):
            ys, start = stim.send(outputs)
            if start:
                im.request_start(start), fm.request_start(start)
            outputs = im.tick(ys)
            fo = fm.tick(ys)
            for i in range(cfg.channels):
                du = abs(outputs["u"][i] * scale - fo["u"][i])
                worst = max(worst, du)
                if abs(outputs["u"][i]) < d.u_limit_raw:
                    unsat.append(du)
        out[mode] = {"ticks": ticks, "max_u_diff_volts": worst,
                     "median_u_diff_volts_unsaturated": float(np.median(unsat)) if unsat else None,
                     "u_lsb_volts": scale}
    return out


def build_parser():
    ap = cli.Parser(prog="python -m gen.report", description=__doc__.splitlines()[0])
    design_file.add_design_arguments(ap, default_preset="simulation")
    ap.add_argument("--out", default="build/reports", type=cli.output_dir(),
                    help="where accuracy.md, .json and the plots go")
    ap.add_argument("--ticks", type=cli.int_range(1, 1_000_000, note=(
        "per stimulus, both models in Python: a bound against a typo starting an hours-long "
        "run")), default=20000, help="ticks of each control-output stimulus")
    return ap


def main(argv=None):
    return cli.run(build_parser(), _main, argv, with_provenance=True)


def _main(args, prov):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    design = design_file.resolve_design(args)
    cfg = design.controller
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    full = cfg.sensor_max_counts
    disp = sorted(set(np.unique(np.geomspace(16, full, 48).astype(int)).tolist()
                      + [-full, -40000, -1000, full]))
    prof = profile_errors(cfg, disp)
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for key, a in (("pos_err_pct", ax[0]), ("vel_err_pct", ax[1])):
        for sign, style, label in ((1, "o-", "moving up"), (-1, "s", "moving down")):
            rows = sorted((r for r in prof if np.sign(r["displacement_counts"]) == sign),
                          key=lambda r: abs(r["displacement_counts"]))
            a.semilogx([abs(r["displacement_counts"]) for r in rows], [r[key] for r in rows],
                       style, ms=3, label=label)
        a.legend()
    ax[0].set(xlabel="|displacement| (counts)", ylabel="max position error (% of displacement)",
              title="(a) position profile, fixed vs double")
    ax[1].set(xlabel="|displacement| (counts)", ylabel="max velocity error (% of peak)",
              title="(b) velocity profile, fixed vs double")
    for a in ax:
        a.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "accuracy_profile.png", dpi=110)
    plt.close(fig)

    fal_cases = [("position fal (preset)", cfg.alpha_p, cfg.delta_p, cfg.fal_p_xmax_counts),
                 ("velocity fal (preset)", cfg.alpha_v, cfg.delta_v,
                  cfg.fal_v_xmax_counts_per_tick),
                 ("paper Fig. 7b (alpha 0.75, delta 100)", 0.75, 100.0, cfg.fal_p_xmax_counts)]
    fal_rows = []
    fig, ax = plt.subplots(1, len(fal_cases), figsize=(15, 4))
    for a, (label, alpha, delta, xm) in zip(ax, fal_cases):
        e, fx, fd = fal_errors(cfg, alpha, delta, xm)
        err = fx - fd
        a.plot(e, err)
        a.set(xlabel="e", ylabel="fal fixed - fal double", title=label)
        a.grid(True, alpha=0.3)
        fal_rows.append({"case": label, "alpha": alpha, "delta": delta, "x_max": xm,
                         "max_abs_err": float(np.max(np.abs(err))),
                         "max_rel_err_pct_beyond_delta": float(np.max(
                             np.abs(err[e > delta]) / np.abs(fd[e > delta])) * 100),
                         "max_abs_err_within_delta": float(np.max(np.abs(err[e <= delta])))})
    fig.tight_layout()
    fig.savefig(out / "accuracy_fal.png", dpi=110)
    plt.close(fig)

    uerr = u_errors(cfg, args.ticks)
    result = {"design": design.describe(), "profile": prof, "fal": fal_rows, "u": uerr,
              "provenance": prov,
              "summary": {
                  "max_pos_err_pct": max(r["pos_err_pct"] for r in prof),
                  "max_vel_err_pct": max(r["vel_err_pct"] for r in prof),
                  "all_end_exact": all(r["end_exact"] for r in prof)}}
    (out / "accuracy.json").write_text(json.dumps(result, indent=2))
    s = result["summary"]
    lines = [f"# Accuracy of the fixed-point core ({design.source}, design hash "
             f"{design.hash})", "",
             "Generated by `make report` (`python -m gen.report`). Fixed point = the integer "
             "model, which the RTL equals bit for bit; double = `gen.model.FloatModel`.", "",
             "## Motion profile (analogue of Fig. 6)", "",
             f"Over {len(prof)} displacements from 16 counts to the full 16-bit range (both "
             f"directions): largest position error **{s['max_pos_err_pct']:.3g} %** of the "
             f"displacement, largest velocity error **{s['max_vel_err_pct']:.3g} %** of the peak "
             f"velocity; every maneuver ends exactly on its target: {s['all_end_exact']}.", "",
             "![profile](accuracy_profile.png)", "",
             "| displacement (counts) | tf (ticks) | max pos err (% of D) "
             "| max vel err (% of peak) |",
             "|---:|---:|---:|---:|"]
    for r in prof[:: max(1, len(prof) // 12)]:
        lines.append(f"| {r['displacement_counts']} | {r['tf_ticks']} | {r['pos_err_pct']:.3g} "
                     f"| {r['vel_err_pct']:.3g} |")
    lines += ["", "## fal() (analogue of Fig. 7b)", "",
              "| case | alpha | delta | x_max | max abs err | max abs err, |e|<=delta | "
              "max rel err beyond delta (%) |", "|---|---:|---:|---:|---:|---:|---:|"]
    for r in fal_rows:
        lines.append(f"| {r['case']} | {r['alpha']} | {r['delta']} | {r['x_max']} | "
                     f"{r['max_abs_err']:.3g} | {r['max_abs_err_within_delta']:.3g} | "
                     f"{r['max_rel_err_pct_beyond_delta']:.3g} |")
    lines += ["", "Beyond x_max the input is clamped (the n-PD saturates); both models do it.",
              "", "![fal](accuracy_fal.png)", "",
              "## Control output", "",
              "Integer vs double model on the same sensor sequences (the RTL equals the "
              "integer model):", "", "| stimulus | ticks | max abs(u_int - u_float) (V) | "
              "median over unsaturated ticks (V) | u LSB (V) |", "|---|---:|---:|---:|---:|"]
    for mode, r in uerr.items():
        med = r["median_u_diff_volts_unsaturated"]
        lines.append(f"| {mode} | {r['ticks']} | {r['max_u_diff_volts']:.4g} | "
                     f"{med:.3g} | {r['u_lsb_volts']:.3g} |" if med is not None else
                     f"| {mode} | {r['ticks']} | {r['max_u_diff_volts']:.4g} | - | "
                     f"{r['u_lsb_volts']:.3g} |")
    (out / "accuracy.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
