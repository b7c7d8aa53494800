"""``report.md`` of the section-VI experiments: our Tables IV and V beside the paper's.

Reads what :mod:`sim.experiments` wrote under ``<out>/results`` (one JSON per table and
variant) and the chunk records under ``<out>/chunks`` (for the response figures), and writes
``<out>/report.md`` with PNG figures in ``<out>/figures``:

- Table IV and Table V, ours beside the paper's (measured sensor signal, as the paper), the
  settled fraction, the same statistics on the true slider position and with the
  ``entry_rule="last"`` reading of the steady-state rule;
- the RTL vs float ADRC comparison for the same maneuvers, and the RTL vs IntModel check;
- histograms of the settling times and steady-state errors;
- the responses whose settling time is closest to the mean (the paper's Figs. 10 and 11, and
  the same for Table IV): position (measured, true, reference), estimated velocity z2,
  estimated disturbance z3, control voltage u;
- the variants (observer form, feed-forward), and why our numbers differ from the paper's.

Every number in the report comes from those files; nothing is typed in except the paper's own
tables (``PAPER_TABLE4``/``PAPER_TABLE5`` in :mod:`sim.experiments.paper`).
"""

from __future__ import annotations

import json
import math
import pathlib

import numpy as np

from gen.config import preset
from gen.design import derive
from sim.experiments.margins import markdown_tables as margin_tables_md
from sim.experiments.paper import PAPER_TABLE4, PAPER_TABLE5
from sim.plant import CENTRE_COUNTS

__all__ = ["write_report", "closest_to_mean", "load_results"]

_LABEL = {"rtl": "RTL", "int": "IntModel", "float": "float ADRC"}
_STATS = (("mean", "Mean"), ("max", "Max"), ("min", "Min"), ("std", "σ"))


def load_results(out):
    """``{file stem: result dict}`` of ``<out>/results/*.json``."""
    res = {}
    for p in sorted((pathlib.Path(out) / "results").glob("*.json")):
        res[p.stem] = json.loads(p.read_text())
    return res


def closest_to_mean(maneuvers):
    """The settled maneuver whose settling time is closest to the mean (ties: the first)."""
    settled = [m for m in maneuvers if m["settled"]]
    if not settled:
        return None
    mean = float(np.mean([m["settling_ms"] for m in settled]))
    return min(settled, key=lambda m: (abs(m["settling_ms"] - mean), m["index"]))


def _f(x, digits=2):
    return "-" if x is None else f"{x:.{digits}f}"


def _pct(x):
    return "-" if x is None else f"{100 * x:.1f} %"


# --- figures ------------------------------------------------------------------------------------


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _histograms(path, settle_ms, ess_um_by_ch, title, paper_mean_ms=None):
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    ax = axes[0]
    if settle_ms:
        ax.hist(settle_ms, bins=20, color="tab:blue", alpha=0.8)
        ax.axvline(np.mean(settle_ms), color="k", lw=1, label=f"mean {np.mean(settle_ms):.2f} ms")
    if paper_mean_ms is not None:
        ax.axvline(paper_mean_ms, color="tab:red", lw=1, ls="--",
                   label=f"paper mean {paper_mean_ms:.2f} ms")
    ax.set_xlabel("settling time (ms)")
    ax.set_ylabel("maneuvers")
    ax.legend(fontsize=8)
    ax = axes[1]
    for ch, v in enumerate(ess_um_by_ch):
        if v:
            ax.hist(v, bins=20, alpha=0.5, label=f"e_ss{ch + 1}" if len(ess_um_by_ch) > 1
                    else "e_ss")
    ax.set_xlabel("absolute steady-state error (um)")
    ax.legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _chunk_record(out, spec_name, chunk_index):
    p = pathlib.Path(out) / "chunks" / spec_name / f"chunk_{chunk_index:04d}.npz"
    if not p.exists():
        return None
    with np.load(p, allow_pickle=False) as z:
        rec = {k: z[k] for k in z.files}
    rec["info"] = json.loads(str(rec.pop("info_json")))
    return rec


def _response_figure(path, rec, m, cfg, title, float_rec=None, pre_ticks=20):
    """Four panels like the paper's Figs. 9-11 for maneuver ``m`` of chunk record ``rec``."""
    plt = _plt()
    T = cfg.period_s
    gain_mm = cfg.sensor_gain_counts_per_um * 1000.0
    starts = [int(s) for s in rec["start_ticks"]]
    j = starts.index(int(m["start_tick"]))
    a = max(0, starts[j] - pre_ticks)
    b = starts[j + 1] if j + 1 < len(starts) else len(rec["meas"])
    t_ms = (np.arange(a, b) - starts[j]) * T * 1e3
    n = rec["meas"].shape[1]
    colors = ("tab:blue", "tab:orange", "tab:green")
    fig, axes = plt.subplots(2, 2, figsize=(11, 6.5), sharex=True)
    ax = axes[0, 0]
    for i in range(n):
        c = colors[i % 3]
        ax.plot(t_ms, (rec["meas"][a:b, i] - CENTRE_COUNTS) / gain_mm, color=c, lw=0.5,
                alpha=0.6, label=f"measured {i + 1}")
        ax.plot(t_ms, (rec["true"][a:b, i] - CENTRE_COUNTS) / gain_mm, color=c, lw=1.0,
                label=f"true {i + 1}")
        ax.plot(t_ms, (rec["ref"][a:b, i] - CENTRE_COUNTS) / gain_mm, color=c, lw=0.8, ls="--",
                label=f"reference {i + 1}")
        if float_rec is not None:
            ax.plot(t_ms, (float_rec["true"][a:b, i] - CENTRE_COUNTS) / gain_mm, color="k",
                    lw=0.5, ls=":", label="float ADRC (true)" if i == 0 else None)
    if m["settling_ms"] is not None:
        ax.axvline(m["settling_ms"], color="grey", lw=0.8, ls="-.",
                   label=f"t_s = {m['settling_ms']:.2f} ms")
    ax.set_ylabel("(a) position (mm)")
    ax.legend(fontsize=6, ncol=2, loc="upper left")
    # Inset: true position minus target (um) after the profile, with the +-30 um band, where
    # the full-stroke scale hides what the metric looks at.
    tail = t_ms >= 0.6 * (m.get("tf_ms") or 0.0)
    ins = ax.inset_axes([0.5, 0.12, 0.47, 0.42])
    for i in range(n):
        err_um = (rec["true"][a:b, i] - m["targets_counts"][i]) / cfg.sensor_gain_counts_per_um
        ins.plot(t_ms[tail], err_um[tail], color=colors[i % 3], lw=0.7)
    for y in (-30.0, 30.0):
        ins.axhline(y, color="grey", lw=0.6, ls="--")
    ins.set_ylim(-120, 120)
    ins.tick_params(labelsize=6)
    ins.set_title("true - target (um), ±30 um", fontsize=6)
    panels = ((axes[0, 1], "z2", 1.0 / gain_mm / T, "(b) estimated velocity z2 (mm/s)"),
              (axes[1, 0], "z3", 1.0 / gain_mm / T ** 2 / 1e3,
               "(c) estimated disturbance z3 (m/s²)"),
              (axes[1, 1], "u", 1.0, "(d) control voltage u (V)"))
    for ax, key, k, label in panels:
        for i in range(n):
            ax.plot(t_ms, rec[key][a:b, i].astype(float) * k, color=colors[i % 3], lw=0.7,
                    label=f"actuator {i + 1}" if n > 1 else None)
        ax.set_ylabel(label)
        if n > 1:
            ax.legend(fontsize=6)
    for ax in axes.flat:
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("time from the new target (ms)")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


# --- tables -------------------------------------------------------------------------------------


def _table4_md(r, paper):
    lines = ["| statistic | t_sm (ms) ours | t_sm paper | e_ss1 (um) ours | e_ss1 paper "
             "| e_ss2 ours | e_ss2 paper | e_ss3 ours | e_ss3 paper |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for key, label in _STATS:
        row = [label, _f(r["settling_ms"][key]), _f(paper["settling_ms"][key])]
        for ch in range(3):
            row += [_f(r["ess_um"][ch][key], 4), _f(paper["ess_um"][ch][key], 4)]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def _stats_row(name, s, ess, digits=2):
    ess = ess if isinstance(ess, list) else [ess]
    row = [name, str(s.get("n_settled", "")), _pct(s.get("settled_fraction"))]
    row += [_f(s["settling_ms"][k]) for k in ("mean", "max", "min", "std")]
    row += [_f(e["mean"], 2) + " / " + _f(e["max"], 2) for e in ess]
    return "| " + " | ".join(row) + " |"


def _summary_table(rows, n_ess):
    head = ("| run | settled | fraction | t_s mean (ms) | max | min | σ | "
            + " | ".join(f"e_ss{c + 1} mean / max (um)" if n_ess > 1 else "e_ss mean / max (um)"
                         for c in range(n_ess)) + " |")
    sep = "|---|---:|---:|---:|---:|---:|---:|" + "---:|" * n_ess
    return "\n".join([head, sep] + [_stats_row(name, s, s["ess_um"]) for name, s in rows])


def _table5_md(r, paper):
    lines = ["| statistic | nominal t_ss (ms) ours | paper | nominal e_ss (um) ours | paper "
             "| perturbed t_ss (ms) ours | paper | perturbed e_ss (um) ours | paper |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for key, label in _STATS:
        row = [label]
        for w in ("nominal", "perturbed"):
            row += [_f(r[w]["settling_ms"][key]), _f(paper[w]["settling_ms"][key], 4),
                    _f(r[w]["ess_um"][key], 4), _f(paper[w]["ess_um"][key], 4)]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def _controller(c, cfg):
    return {"rtl": f"the RTL (native Verilator harness, {cfg.tick_cycles} cycles per "
                   f"{cfg.period_s * 1e6:.0f} us tick)",
            "int": "the bit-exact IntModel (not the RTL)",
            "float": "the float ADRC (not the RTL)"}[c]


def _prov(r):
    dirty = r.get("dirty_paths") or []
    return (f"`{r['command']}` at commit `{r['commit']}` ({r.get('source_tree', 'working tree')})"
            + (f" (uncommitted changes in: {', '.join(dirty)})" if dirty else " (clean)")
            + f", {r['date_utc']} UTC, load average at the end "
            + ", ".join(f"{x:.1f}" for x in r["load_average"]) + f" on {r['cpu_count']} cores")


def _wall(r):
    """This command's wall time per run (0 for chunks it reused), and the closed-loop time of
    all the chunks, summed over chunks whenever they were run (process-seconds: with two
    processes the wall time of that run was about half)."""
    parts = [f"{k}: {v:.0f} s" for k, v in r["wall_s_runs"].items()]
    loops = []
    for w in ("", "nominal", "perturbed"):
        rr = r if not w else r.get(w)
        if rr is None or "loop_wall_s_sum" not in rr:
            continue
        tag = f"{w} " if w else ""
        loops.append(f"{tag}{rr['controller']} {rr['loop_wall_s_sum']:.0f} s")
        if "float" in rr and "loop_wall_s_sum" in rr["float"]:
            loops.append(f"{tag}float {rr['float']['loop_wall_s_sum']:.0f} s")
    return (", ".join(parts) + "; closed-loop time summed over all chunks (process-s): "
            + ", ".join(loops))


# --- the report -----------------------------------------------------------------------------------


def _largest(res, prefix):
    """The result with the most maneuvers among ``prefix`` and ``prefix_n<N>``."""
    runs = [v for k, v in res.items() if k == prefix or k.startswith(prefix + "_n")]
    if not runs:
        return None
    return max(runs, key=lambda v: v["n"] if "n" in v else v["nominal"]["n"])


def write_report(out, argv=()):
    """Write ``<out>/report.md`` (and its figures) from the stored results; returns its path."""
    out = pathlib.Path(out)
    figs = out / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    res = load_results(out)
    md = ["# Section VI experiments with the RTL in the loop: Table IV and Table V", "",
          "Generated by `python -m sim.experiments report` from the results under "
          f"`{out.name}/results` (one JSON per run; `table4.json` and `table5.json` are the "
          "baseline's). Every figure below was measured by the command and commit given with "
          "its table. The paper's numbers are its Tables IV and V.", ""]
    t4 = _largest(res, "table4_baseline")
    if t4 is not None:
        md += _section_table4(t4, res, out, figs, PAPER_TABLE4)
    else:
        md += ["## Table IV", "", "Not run yet: `python -m sim.experiments table4`.", ""]
    t5 = _largest(res, "table5_baseline")
    if t5 is not None:
        md += _section_table5(t5, res, out, figs, PAPER_TABLE5)
    else:
        md += ["## Table V", "", "Not run yet: `python -m sim.experiments table5`.", ""]
    md += _section_variants(res)
    md += _section_robustness(res, figs)
    md += _section_tuning(out, res, figs)
    md += _section_why(res)
    path = out / "report.md"
    path.write_text("\n".join(md) + "\n")
    return path


def _section_table4(r, res, out, figs, paper):
    cfg = preset("simulation").replace(**{k: r["config"][k] for k in
                                          ("observer_form", "feedforward")})
    md = ["## Table IV: Monte Carlo on the manipulator (co-simulation)", "",
          f"Run: {_prov(r)}. Wall time of the closed-loop runs ({r['jobs']} processes): "
          f"{_wall(r)}; chunks run now / total: {r['chunks_ran']}.", "",
          f"N = {r['n']} maneuvers, {_controller(r['controller'], cfg)} in the loop with the "
          "MuJoCo manipulator, "
          f"preset `simulation` (Table III), sensor noise ±{r['plant']['noise_counts']:.0f} "
          f"counts uniform. Targets uniform within ±{r['target_half_mm']} mm of the centre "
          f"(seed {r['seed']}), {r['segment_ms']} ms from one maneuver's start to the next, "
          f"chunks of {r['chunk_size']} maneuvers (each chunk a fresh plant at rest at the "
          f"previous target). tf from the core's tf table: "
          + ", ".join(f"{v:.2f}" for v in r["tf_ms"]["values_ms"])
          + f" ms (mean over the maneuvers {r['tf_ms']['mean']:.2f} ms).", "",
          "Parallel runs equal a serial one: the chunks are part of the experiment's "
          "definition (fixed size, each with its own plant, noise seed and controller, nothing "
          "passed between chunks), so any number of processes computes the same chunks; the "
          "per-chunk trace hashes are in the results JSON and "
          "tests/sim/experiments/test_runner.py checks one process against two.", "",
          f"Settled: {r['n_settled']} of {r['n']} ({_pct(r['settled_fraction'])}); the "
          "statistics are over the settled maneuvers. Measured sensor signal, as the paper:", "",
          _table4_md(r, paper), ""]
    c = _LABEL[r["controller"]]
    rows = [(f"{c}, measured (as the paper)", r),
            (f"{c}, true slider position", r["true_position"]),
            (f"{c}, measured, entry_rule=\"last\"", r["entry_rule_last"])]
    if "float" in r:
        rows += [("float ADRC, measured", r["float"]),
                 ("float ADRC, true position", r["float"]["true_position"])]
    md += ["Same maneuvers, other readings (e_ss as mean / max):", "", _summary_table(rows, 3), ""]
    md += _checks_md(r)
    settle = [m["settling_ms"] for m in r["maneuvers"] if m["settled"]]
    ess = [[m["ess_um"][c] for m in r["maneuvers"] if m["settled"]] for c in range(3)]
    _histograms(figs / "table4_hist.png", settle, ess,
                f"Table IV, {_LABEL[r['controller']]} in the loop, N = {r['n']}",
                paper["settling_ms"]["mean"])
    md += ["![Table IV histograms](figures/table4_hist.png)", ""]
    m = closest_to_mean(r["maneuvers"])
    if m is not None:
        names = r.get("spec_names", {})
        main_c = r["controller"]
        rec = _chunk_record(out, names.get(main_c, ""), m["chunk"])
        frec = (_chunk_record(out, names["float"], m["chunk"])
                if "float" in names and main_c != "float" else None)
        if rec is not None:
            _response_figure(figs / "table4_closest_to_mean.png", rec, m, cfg,
                             f"Table IV maneuver {m['index']}: settling {m['settling_ms']:.2f} ms "
                             f"(mean {np.mean(settle):.2f} ms)", float_rec=frec)
            md += [f"Maneuver {m['index']}, the one closest to the mean settling time "
                   f"({m['settling_ms']:.2f} ms; targets {m['targets_counts']} counts, "
                   f"tf {m['tf_ms']:.2f} ms):", "",
                   "![Table IV response](figures/table4_closest_to_mean.png)", ""]
    return md


def _checks_md(r):
    md = []
    checked = r.get("intmodel_checked_chunks") or []
    if checked:
        md.append(f"- RTL vs bit-exact IntModel, every output of every tick of chunk(s) "
                  f"{checked}: {r['rtl_vs_intmodel_mismatches']} mismatches.")
    else:
        md.append("- No chunk of this run was shadowed by the IntModel (`--check`).")
    if "rtl_vs_float" in r:
        d = r["rtl_vs_float"]
        sd = d["settling_diff_ms"]
        md.append(f"- RTL vs float ADRC on the same maneuvers, plant and noise: largest true "
                  f"position difference {d['max_true_position_diff_um']:.2f} um, largest voltage "
                  f"difference {d['max_voltage_diff_volts']:.3f} V; settled status differs in "
                  f"{d['n_settled_status_differs']} maneuvers; settling time RTL - float over "
                  f"the {d['n_both_settled']} maneuvers both settled: "
                  + ("-" if sd is None else f"mean {sd['mean']:+.3f} ms, mean |.| "
                     f"{sd['mean_abs']:.3f} ms, max |.| {sd['max_abs']:.3f} ms") + ".")
    md.append(f"- Largest loop-closure error of the plant: {r['loop_violation_um']:.3f} um.")
    return md + [""]


def _section_table5(r, res, out, figs, paper):
    cfg = preset("experiment", channels=1).replace(
        **{k: r["config"][k] for k in ("observer_form", "feedforward")})
    md = ["## Table V: the single-actuator rig, nominal and perturbed moving mass", "",
          f"Run: {_prov(r)}. Wall time of the closed-loop runs ({r['jobs']} processes): "
          f"{_wall(r)}.", "",
          f"N = {r['nominal']['n']} trials per plant, "
          f"{_controller(r['nominal']['controller'], cfg)} in the loop with the MuJoCo voice "
          f"coil, preset `experiment` (Table III), {r['log_ticks']} ticks logged after each new "
          f"target (the next trial starts right after), targets uniform within "
          f"±{r['target_half_mm']} mm (seed {r['seed']}); moving mass "
          f"{r['nominal']['moving_mass_kg'] * 1e3:.2f} g, then "
          f"{r['perturbed']['moving_mass_kg'] * 1e3:.2f} g without retuning, the same targets "
          f"and noise. Impulse noise: "
          + (f"{r['impulse_noise']}" if r.get("impulse") else "off") + ".", "",
          f"Settled: nominal {r['nominal']['n_settled']} of {r['nominal']['n']} "
          f"({_pct(r['nominal']['settled_fraction'])}), perturbed "
          f"{r['perturbed']['n_settled']} of {r['perturbed']['n']} "
          f"({_pct(r['perturbed']['settled_fraction'])}).", "",
          _table5_md(r, paper), "",
          f"Ratio of mean settling times perturbed / nominal: ours "
          f"{_f(r['settling_mean_ratio_perturbed_over_nominal'], 3)}, paper "
          f"{r['paper_ratio']:.3f}.", ""]
    rows = []
    for w in ("nominal", "perturbed"):
        rw = r[w]
        c = _LABEL[rw["controller"]]
        rows += [(f"{w}: {c}, measured", rw), (f"{w}: {c}, true position", rw["true_position"]),
                 (f"{w}: {c}, entry_rule=\"last\"", rw["entry_rule_last"])]
        if "float" in rw:
            rows += [(f"{w}: float ADRC, measured", rw["float"])]
    md += ["Other readings:", "", _summary_table(rows, 1), ""]
    for w in ("nominal", "perturbed"):
        md += [f"{w}:"] + _checks_md(r[w])
    settle = {w: [m["settling_ms"] for m in r[w]["maneuvers"] if m["settled"]]
              for w in ("nominal", "perturbed")}
    for k, w in enumerate(("nominal", "perturbed")):
        ess = [[m["ess_um"][0] for m in r[w]["maneuvers"] if m["settled"]]]
        _histograms(figs / f"table5_{w}_hist.png", settle[w], ess,
                    f"Table V, {w} plant, {_LABEL[r[w]['controller']]} in the loop, "
                    f"N = {r[w]['n']}",
                    paper[w]["settling_ms"]["mean"])
        md += [f"![Table V {w} histograms](figures/table5_{w}_hist.png)", ""]
        m = closest_to_mean(r[w]["maneuvers"])
        if m is None:
            continue
        rec = _chunk_record(out, r.get("spec_names", {}).get(f"{w}/{r[w]['controller']}", ""),
                            m["chunk"])
        if rec is None:
            continue
        fig = f"table5_{w}_closest_to_mean.png"
        _response_figure(figs / fig, rec, m, cfg,
                         f"Table V {w} trial {m['index']} (as the paper's Fig. {10 + k}): "
                         f"settling {m['settling_ms']:.2f} ms (mean {np.mean(settle[w]):.2f} ms)")
        md += [f"{w.capitalize()} trial {m['index']}, closest to the mean settling time "
               f"({m['settling_ms']:.2f} ms; target {m['targets_counts'][0]} counts, tf "
               f"{m['tf_ms']:.2f} ms), like the paper's Fig. {10 + k}:", "",
               f"![Table V {w} response](figures/{fig})", ""]
        md += _unsettled_figure(out, figs, r, w, cfg)
    return md


def _unsettled_figure(out, figs, r, w, cfg):
    """The first trial that did not settle within its log, if any (what goes wrong)."""
    bad = [m for m in r[w]["maneuvers"] if not m["settled"]]
    if not bad:
        return []
    m = bad[0]
    rec = _chunk_record(out, r.get("spec_names", {}).get(f"{w}/{r[w]['controller']}", ""),
                        m["chunk"])
    if rec is None:
        return []
    fig = f"table5_{w}_first_unsettled.png"
    _response_figure(figs / fig, rec, m, cfg,
                     f"Table V {w} trial {m['index']}: not settled within the log")
    e = m["ess_um"][0]
    return [f"{len(bad)} {w} trials did not settle within the {r['log_ticks']}-tick log; the "
            f"first of them, trial {m['index']} (target {m['targets_counts'][0]} counts, tf "
            f"{m['tf_ms']:.2f} ms, |steady value - target| "
            f"{'-' if e is None else f'{e:.1f}'} um):", "",
            f"![Table V {w} unsettled](figures/{fig})", ""]


def _section_variants(res):
    md = ["## Variants: observer form and feed-forward", "",
          "The baseline is the paper preset (current observer form, no feed-forward). "
          "`printed` builds eq. (10) as printed; `feedforward` adds the profile's acceleration to "
          "u0. Same targets and noise as the baseline of the same N (a shorter run is a prefix "
          "of the longer one).", ""]
    rows4 = [(f"{k} (N = {v['n']})", v) for k, v in res.items() if k.startswith("table4_")]
    if rows4:
        md += ["Table IV (manipulator, measured signal):", "", _summary_table(rows4, 3), ""]
        for k, v in res.items():
            if k.startswith("table4_"):
                md.append(f"- `{k}`: {_prov(v)}; wall {_wall(v)}.")
        md.append("")
    rows5 = []
    for k, v in res.items():
        if k.startswith("table5_"):
            for w in ("nominal", "perturbed"):
                rows5.append((f"{k} {w} (N = {v[w]['n']})", v[w]))
    if rows5:
        md += ["Table V (single actuator, measured signal):", "", _summary_table(rows5, 1), ""]
        for k, v in res.items():
            if k.startswith("table5_"):
                md.append(f"- `{k}`: ratio perturbed/nominal "
                          f"{_f(v['settling_mean_ratio_perturbed_over_nominal'], 3)}; "
                          f"{_prov(v)}; wall {_wall(v)}.")
        md.append("")
    if not rows4 and not rows5:
        md += ["No variant runs yet.", ""]
    return md


def _heatmap(path, cells, key, title, mass_label, mass_scale, fmt, vmin=None, vmax=None):
    """Friction (rows) x mass (columns) heatmap of ``key`` with the values written in."""
    plt = _plt()
    fcs = sorted({c["friction_n"] for c in cells})
    masses = sorted({c["mass_kg"] for c in cells})
    grid = np.full((len(fcs), len(masses)), np.nan)
    for c in cells:
        v = c[key]
        grid[fcs.index(c["friction_n"]), masses.index(c["mass_kg"])] = np.nan if v is None else v
    fig, ax = plt.subplots(figsize=(1.2 * len(masses) + 2.5, 0.6 * len(fcs) + 1.8))
    im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis", vmin=vmin, vmax=vmax)
    lo, hi = im.get_clim()
    for i in range(len(fcs)):
        for j in range(len(masses)):
            v = grid[i, j]
            text = "-" if np.isnan(v) else fmt.format(v)
            bright = not np.isnan(v) and hi > lo and (v - lo) / (hi - lo) > 0.6
            # Dark text on the bright end of viridis and on empty (unsettled) cells.
            ax.text(j, i, text, ha="center", va="center",
                    color="k" if bright or np.isnan(v) else "w", fontsize=8)
    ax.set_xticks(range(len(masses)), [f"{m * mass_scale:.2f}" for m in masses])
    ax.set_yticks(range(len(fcs)), [f"{f:g}" for f in fcs])
    ax.set_xlabel(mass_label)
    ax.set_ylabel("Coulomb friction (N)")
    ax.set_title(title, fontsize=9)
    fig.colorbar(im, ax=ax)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _cells_table(cells, mass_label, mass_scale):
    lines = [f"| Fc (N) | {mass_label} | settled | t_s mean (ms) | t_s max (ms) | "
             "mean e_ss (um) | ratio to nominal |", "|---:|---:|---:|---:|---:|---:|---:|"]
    for c in sorted(cells, key=lambda c: (c["friction_n"], c["mass_kg"])):
        lines.append(f"| {c['friction_n']:g} | {c['mass_kg'] * mass_scale:.2f} | "
                     f"{_pct(c['settled_fraction'])} | {_f(c['settling_ms']['mean'])} | "
                     f"{_f(c['settling_ms']['max'])} | {_f(c['mean_ess_um'])} | "
                     f"{_f(c['ratio'], 3)} |")
    return lines


def _section_robustness(res, figs):
    runs = [v for k, v in res.items() if k == "robustness" or k.startswith("robustness_n")]
    md = ["## Robustness map: the Table V claim over friction and mass", ""]
    if not runs:
        return md + ["Not run yet: `make robustness` (`N=` for a quick look).", ""]
    r = max(runs, key=lambda v: v["n"])
    ctl = {"rtl": "the RTL (native Verilator harness)",
           "int": "the bit-exact IntModel (not the RTL)"}.get(r["controller"], r["controller"])
    md += [f"N = {r['n']} trials per cell (the same targets and noise in every cell), "
           f"{ctl} in the loop, {r['chunks_ran']} chunks run now and {r['chunks_reused']} "
           f"reused; wall {r['wall_s']:.0f} s on {r['executor']} for "
           f"{r['trial_ticks']} trial-ticks. {_prov(r)}.", "",
           "Single-actuator rig, Table III experiment tuning, Table V's 2047-tick log. Ratio: "
           "the cell's mean settling time over that of the nominal 24.55 g cell of the same "
           "friction, each mean over the trials of its cell that settled (a cell where few "
           "settled has a ratio of few trials; read it with the settled fraction). The paper's "
           f"claim holds when the 52.45 g rig and the nominal one settle every trial and the "
           f"ratio is <= {r['claim_ratio']}.", ""]
    for key, title, fname, fmt, lim in (
            ("ratio", "mean settling ratio to the nominal mass", "robustness_ratio.png",
             "{:.2f}", (None, None)),
            ("settled_fraction", "settled fraction", "robustness_settled.png", "{:.2f}",
             (0.0, 1.0))):
        _heatmap(figs / fname, r["map"], key, f"single rig: {title} (N = {r['n']})",
                 "moving mass (g)", 1e3, fmt, *lim)
        md += [f"![{title}](figures/{fname})", ""]
    holds = [float(fc) for fc, c in r["claim"].items() if c["holds_perturbed"]]
    every = [float(fc) for fc, c in r["claim"].items() if c["holds_every_mass"]]
    md += [f"**Largest friction for which the claim holds with the paper's tuning (52.45 g): "
           f"{f'{max(holds):g} N' if holds else 'none of the grid'}**; for every mass of the "
           f"grid up to {max(r['masses_kg']) * 1e3:.2f} g: "
           f"{f'{max(every):g} N' if every else 'none of the grid'}. "
           "Per friction (52.45 g ratio, claim): "
           + "; ".join(f"{fc} N: {_f(c['perturbed_ratio'], 3)}, "
                       f"{'holds' if c['holds_perturbed'] else 'fails'}"
                       for fc, c in r["claim"].items()) + ".", ""]
    md += _cells_table(r["map"], "mass (g)", 1e3) + [""]
    if r["search"]:
        best = r["search"][0]
        md += [f"### Tuning search at Fc = {r['search_friction_n']:g} N", "",
               "wo x feed-forward x delta_p, each on the nominal and the 52.45 g rig, best "
               "first (ranked by: the claim holds, then the worst settled fraction, then the "
               "ratio's distance from 1, then the nominal mean settling time).", "",
               f"**Best cell: {best['tuning']}: ratio {_f(best['ratio'], 3)}, settled "
               f"{_pct(best['settled_fraction_nominal'])} / "
               f"{_pct(best['settled_fraction_perturbed'])}; the claim "
               f"{'holds' if best['holds'] else 'does not hold'}.** "
               f"{sum(x['holds'] for x in r['search'])} of {len(r['search'])} tunings hold it.",
               "", "| wo | feed-forward | delta_p | ratio | settled nominal / perturbed | "
               "t_s mean nominal / perturbed (ms) | mean e_ss nominal / perturbed (um) | "
               "claim |", "|---:|---|---:|---:|---:|---:|---:|---|"]
        for x in r["search"]:
            t = x["tuning"]
            md.append(f"| {t.get('wo', '-'):g} | {'on' if t.get('feedforward') else 'off'} | "
                      f"{t.get('delta_p', '-'):g} | {_f(x['ratio'], 3)} | "
                      f"{_pct(x['settled_fraction_nominal'])} / "
                      f"{_pct(x['settled_fraction_perturbed'])} | "
                      f"{_f(x['settling_mean_ms_nominal'])} / "
                      f"{_f(x['settling_mean_ms_perturbed'])} | "
                      f"{_f(x['mean_ess_um_nominal'])} / {_f(x['mean_ess_um_perturbed'])} | "
                      f"{'holds' if x['holds'] else 'fails'} |")
        md.append("")
    if r["manipulator"]:
        md += ["### The manipulator: payload x friction", "",
               "Table IV's runs (simulation tuning, 70 ms per maneuver); ratio to Table II's "
               "50 g payload of the same friction; mean e_ss over the three actuators.", ""]
        for key, title, fname in (("ratio", "mean settling ratio to the 50 g payload",
                                   "robustness_manipulator_ratio.png"),
                                  ("settled_fraction", "settled fraction",
                                   "robustness_manipulator_settled.png")):
            _heatmap(figs / fname, r["manipulator"], key, f"manipulator: {title} "
                     f"(N = {r['n']})", "payload (g)", 1e3, "{:.2f}",
                     *((0.0, 1.0) if key == "settled_fraction" else (None, None)))
            md += [f"![manipulator {title}](figures/{fname})", ""]
        md += _cells_table(r["manipulator"], "payload (g)", 1e3) + [""]
    return md


def _section_tuning(out, res, figs):
    """The "tuning" section: the loop's margins, the cross-check with the map, the light
    slider, and the tuner's result beside the paper's tuning (docs/tuning.md derives it)."""
    md = ["## Tuning: the loop's margins and the tuner", ""]
    path = out / "margins" / "margins.json"
    if not path.exists():
        md += ["Margins not computed yet: `make margins`.", ""]
    else:
        mres = json.loads(path.read_text())
        md += [f"Linear loop as built (`{mres.get('command', 'python -m sim.experiments margins')}"
               f"`, commit {mres.get('commit')}): the current-form ESO and the law with the "
               "quantised gains, fal() in its linear zone, ZOH with the core's latency as a "
               "fractional input delay, the plant's 300 us sensor lag, mass, viscous friction, "
               "coil R-L with back-EMF; no Coulomb friction, no saturation.", ""]
        md += margin_tables_md(mres) + [""]
        for r in (r for r in mres["as_built"] if not r["stable"]):
            seen = [c for cc in mres.get("cross_check", {}).values() for c in cc["cells"]
                    if c["mass_kg"] == r["mass_kg"] and c["friction_n"] == 0.0][:1]
            hz = r["w_gm_up_rad_s"] / (2 * math.pi) if r["w_gm_up_rad_s"] else None
            md += [f"**The {r['mass_kg'] * 1e3:.2f} g slider is linearly unstable**: true b / b "
                   f"= {r['b_ratio']:.3f}, closed-loop pole radius {r['pole_radius']:.5f}, GM up "
                   f"{_f(r['gm_up_db'])} dB at {_f(hz, 0)} Hz: it oscillates there, growing "
                   "until fal() and the supply limit it"
                   + (f"; the map settles {_pct(seen[0]['settled_fraction'])} of its trials "
                      "without friction" if seen else "")
                   + " (docs/tuning.md, section 4, follows it trial by trial).", ""]
        md += ["![margins against the b ratio](margins/margins_vs_ratio.png)", ""]
        for r in mres["as_built"]:
            md.append(f"![Bode {r['mass_kg'] * 1e3:.2f} g](margins/bode_m"
                      f"{r['mass_kg'] * 1e3:.2f}g.png)")
        md.append("")
        for name, cc in mres.get("cross_check", {}).items():
            t = cc["threshold"]
            src = mres["cross_check_source"]
            md += [f"**Cross-check, threshold '{name}'** (stated first: stable, GM >= "
                   f"{t['gain_margin_db']:g} dB both ways, PM >= {t['phase_margin_deg']:g} deg "
                   f"predicts that a cell settles every trial), against `{src['command']}` "
                   f"({src['controller']}, N = {src['n']}): {len(cc['misclassified'])} of "
                   f"{len(cc['cells'])} cells misclassified"
                   + (": " + "; ".join(f"{c['friction_n']:g} N / {c['mass_kg'] * 1e3:.2f} g "
                                       f"(predicted {'settles' if c['predicted'] else 'fails'}"
                                       f", settled {_pct(c['settled_fraction'])})"
                                       for c in cc["misclassified"])
                      if cc["misclassified"] else "") + ".", ""]
    tunes = [v for k, v in res.items() if k == "tune" or k.startswith("tune_n")]
    if not tunes:
        return md + ["Tuner not run yet: `make tune`.", ""]
    t = max(tunes, key=lambda v: (v.get("confirm") or {}).get("n", 0))
    b = t["best"]
    md += [f"**Tuner** (`{t.get('command')}`, commit {t.get('commit')}): {t['n_tunings']} "
           f"tunings screened by the margins, {t['n_pass_screen']} passed; range: masses "
           + ", ".join(f"{m * 1e3:.2f}" for m in t["masses_kg"]) + " g x frictions "
           + ", ".join(f"{f:g}" for f in t["frictions_n"]) + " N. Best (IntModel, N = "
           f"{b['n']}, seed {t['seed']}): `{b['tuning']}`, claim holds on every cell: "
           f"{b['holds']}, worst ratio {_f(b['worst_ratio'], 3)}, mean settling "
           f"{_f(b['mean_settling_ms'])} ms. Times (wall, and CPU of the client and its workers): "
           + ", ".join(f"{k} {v:.0f} s" for k, v in t["wall"].items()) + ".", ""]
    md += ["| round | controller | N | tuning | claim holds | worst ratio | mean settling (ms) | "
           "lowest settled fraction |", "|---:|---|---:|---|:-:|---:|---:|---:|"]
    for i, st in enumerate(t["stages"], 1):
        for r in st["rows"][:5]:
            md.append(f"| {i} | {st.get('controller', 'int')} | {st['n']} | "
                      f"{r['tuning'] or 'paper'} | {r['holds']} | {_f(r['worst_ratio'], 3)} | "
                      f"{_f(r['mean_settling_ms'])} | {_f(r['min_settled_fraction'])} |")
    md += ["", "(the five best of each round)", ""]
    c = t.get("confirm")
    if c:
        md += [f"Confirmed with the RTL in the loop, N = {c['n']}, fresh seed {c['seed']}:", "",
               "| tuning | claim holds | worst ratio | mean settling (ms) | cells: Fc (N) / "
               "mass (g): settled, ratio |", "|---|:-:|---:|---:|---|"]
        for r in c["rows"]:
            cells = "; ".join(f"{x['friction_n']:g} / {x['mass_kg'] * 1e3:.2f}: "
                              f"{_pct(x['settled_fraction'])}, {_f(x['ratio'], 3)}"
                              for x in r["cells"])
            md.append(f"| {r['tuning'] or 'paper'} | {r['holds']} | "
                      f"{_f(r['worst_ratio'], 3)} | {_f(r['mean_settling_ms'])} | {cells} |")
        md.append("")
        for r in c["rows"]:
            name = "paper" if not r["tuning"] else "best"
            subs = "; ".join(
                f"Fc <= {x['friction_max_n']:g} N: " + (
                    f"{x['mass_min_kg'] * 1e3:.2f} to {x['mass_max_kg'] * 1e3:.2f} g"
                    if x["mass_min_kg"] is not None else "none")
                for x in r.get("subranges", []))
            md += [f"Largest sub-ranges where the claim holds ({name}): {subs}.", ""]
            for key, title, fmt, lim in (
                    ("ratio", "mean settling ratio to the nominal mass", "{:.3f}", (None, None)),
                    ("settled_fraction", "settled fraction", "{:.2f}", (0.0, 1.0))):
                fname = f"tune_{name}_{key}.png"
                _heatmap(figs / fname, r["cells"], key, f"{name} tuning (RTL, N = {c['n']}, "
                         f"seed {c['seed']}): {title}", "moving mass (g)", 1e3, fmt, *lim)
                md += [f"![{name} {title}](figures/{fname})", ""]
    md += ["![Pareto front](tune/pareto.png)", ""]
    return md


def _section_why(res):
    """Why our numbers differ from the paper's, with the facts of our setup that bear on it."""
    md = ["## Why our numbers differ from the paper's", ""]
    sim = derive(preset("simulation"))
    tf = ", ".join(f"{s.d_max_counts / 5460:.1f} mm: {s.tf_s * 1e3:.2f} ms"
                   for s in sim.tf_segments)
    poles = {k: ", ".join(f"{abs(p):.3f}" for p in v) for k, v in sim.poles.items()}
    md += [f"- **The tf table is ours.** The paper does not give its tf values. Ours is derived "
           f"from the actuator (Table I) so that the cycloid's feed-forward part needs at most "
           f"{sim.cfg.tf_supply_fraction:.0%} of the ±{sim.cfg.supply_volts:.0f} V supply, by "
           f"largest displacement (segment upper edge: tf): {tf}. The settling time of a "
           f"maneuver is dominated by its tf (the reference reaches the target at tf; the "
           f"response enters the ±30 um band shortly before), so the distribution of t_sm "
           f"follows the distribution of tf over our random maneuvers.",
           ] + _why_data(res) + [
           "- **The plant geometry is ours** (NOTES.md: links leaning 40° tangentially, "
           "attachment radius 20 mm, link 48 mm); the paper's manipulator follows its ref. [23] "
           "with masses and inertias of Table II, which our model uses, but not its geometry.",
           "- **The observer form.** The eq. (13) gains place all observer poles at "
           "exp(-wo T) only for the current form; magnitudes of the poles of our builds "
           "(simulation preset): " + "; ".join(f"{k}: {v}" for k, v in poles.items())
           + ". The paper's own form is not known; the `printed` variant shows the effect.",
           "- **The steady-state rule.** The paper's 'first quiet window' rule calls a channel "
           "that barely moves steady from the start; its steady value is then the mean of the "
           "whole segment and its settling time can be 0. The `entry_rule=\"last\"` rows show "
           "how much the statistics depend on this reading, as the paper itself remarks.",
           "- **Table V is a simulation here**, not the DE0-Nano rig: our voice-coil model has "
           "the Table I parameters, uniform ±8 counts of noise and (optionally) impulse noise of "
           "our choosing; the paper's measured rig had unmodelled effects (its sensor gain "
           "differs, 5.43 vs 5.46 counts/um, and impulse noise of unknown rate).", ""]
    return md


def _why_data(res):
    """Measured facts behind the differences: tf per maneuver against settling time, the
    steady-state errors, and the Table V plant gain against the controller's b."""
    md = []
    r4 = _largest(res, "table4_baseline")
    if r4 is not None and r4["n_settled"]:
        ours = max(e["max"] for e in r4["ess_um"])
        paper = max(e["max"] for e in PAPER_TABLE4["ess_um"])
        ours_means = ", ".join(f"{e['mean']:.2f}" for e in r4["ess_um"])
        paper_means = ", ".join(f"{e['mean']:.2f}" for e in PAPER_TABLE4["ess_um"])
        md.append(f"- **Table IV steady-state errors.** Our largest e_ss is {ours:.2f} um "
                  f"(means {ours_means} um), the paper's {paper:.2f} um (means {paper_means} "
                  f"um). "
                  + ("A steady-state error beyond the ±30 um band means the paper found, in "
                     "some maneuvers, a steady value far from the target; none of ours is. The "
                     "paper does not say why (its friction and sensor models, or its steady-state "
                     "detection); our plant holds the target to a few um once the ESO has "
                     "absorbed the friction." if paper > 30.0 >= ours else ""))
    r5 = _largest(res, "table5_baseline")
    if r5 is not None:
        cfg = preset("experiment", channels=1)
        ks = cfg.sensor_gain_counts_per_um * 1e6
        parts = []
        for w in ("nominal", "perturbed"):
            mass = r5[w]["moving_mass_kg"]
            b_plant = cfg.motor_constant_n_per_a * ks / (cfg.coil_resistance_ohm * mass)
            parts.append(f"{w} {mass * 1e3:.2f} g: plant b = Kt Ks / (R m) = {b_plant:.3g}, "
                         f"{b_plant / cfg.b:.2f} x the controller's b = {cfg.b:.3g}")
        ratio = r5["settling_mean_ratio_perturbed_over_nominal"]
        paper_ratio = r5["paper_ratio"]
        verdict = ("" if ratio is None else
                   " Our simulated rig therefore does not reproduce the paper's claim of similar "
                   "performance for both masses." if ratio > 1.3 * paper_ratio else
                   " Like the paper's, our rig performs similarly with both masses.")
        md.append(f"- **Table V: plant gain against b.** {'; '.join(parts)} (coil inductance and "
                  f"friction left out). Settled: nominal "
                  f"{_pct(r5['nominal']['settled_fraction'])}, perturbed "
                  f"{_pct(r5['perturbed']['settled_fraction'])}; mean settling ratio "
                  f"perturbed/nominal {_f(ratio, 3)} against the paper's {paper_ratio:.3f}."
                  + verdict + " Where our trials settle late or not at all, the slider comes "
                  "to rest "
                  "outside the ±30 um band when the profile ends (Coulomb friction of Table I, "
                  "0.5 N, holds it) and creeps in only as the slow observer (wo = "
                  f"{cfg.wo:.0f} rad/s) builds up the disturbance estimate; see the figures of "
                  "the first unsettled trials above. The paper's rig is real hardware whose "
                  "friction we do not know (Table I's friction values are 'assumed for "
                  "simulation').")
    for key, label in (("table4_baseline", "Table IV"), ("table5_baseline", "Table V nominal")):
        r = _largest(res, key)
        if r is None:
            continue
        ms = r["maneuvers"] if key.startswith("table4") else r["nominal"]["maneuvers"]
        tfs = [m["tf_ms"] for m in ms]
        counts = {v: tfs.count(v) for v in sorted(set(tfs))}
        lag = [m["settling_ms"] - m["tf_ms"] for m in ms if m["settled"]]
        zero = sum(1 for m in ms if m["settled"] and m["settling_ms"] == 0.0)
        md.append(f"- **{label}: the targets are ours** (uniform per actuator within the stroke; "
                  f"the paper's maneuvers are 'arbitrary'). tf of our {len(ms)} maneuvers: "
                  + ", ".join(f"{v:.2f} ms x {n}" for v, n in counts.items())
                  + (f". Settling time minus tf over the settled ones: mean "
                     f"{np.mean(lag):+.2f} ms, range {min(lag):+.2f} .. {max(lag):+.2f} ms"
                     + (", so the settling-time statistics are essentially those of our tf "
                        "table over our target distribution, shifted by that much."
                        if max(lag) - min(lag) < 3.0 else
                        ": settling is not set by tf alone here.") if lag else ".")
                  + (f" {zero} settled maneuvers have a settling time of 0: the move (of every "
                     f"channel that matters) is smaller than the ±30 um band, so the response "
                     f"never leaves it; they are in the statistics, as the paper's rule has "
                     f"them." if zero else ""))
    return md
