"""Scoring of chunked runs with :mod:`sim.experiments.metrics` (the paper's section VI)."""

import numpy as np

from gen.design import derive
from sim.experiments import metrics
from sim.plant import CENTRE_COUNTS

__all__ = ["score_records", "table_summary", "mean_settling_ratio", "tf_of_maneuvers",
           "analyse"]


def score_records(records, cfg, which="meas", entry_rule="first"):
    """Section-VI metrics of every maneuver of a chunked run, in global maneuver order.

    ``records`` are chunk records (``meas``/``true``, ``start_ticks``, ``targets_counts`` and
    ``info["first"]``, the chunk's first maneuver index). Returns the list of
    :func:`sim.experiments.metrics.evaluate_maneuvers` dicts with ``index`` made global and
    ``chunk`` added.
    """
    out = []
    for rec in sorted(records, key=lambda r: r["info"]["first"]):
        ms = metrics.evaluate_maneuvers(
            rec[which], [int(s) for s in rec["start_ticks"]], rec["targets_counts"],
            tick_us=cfg.period_s * 1e6,
            sensor_gain_counts_per_um=cfg.sensor_gain_counts_per_um, entry_rule=entry_rule)
        for m in ms:
            m["index"] += rec["info"]["first"]
            m["chunk"] = rec["info"]["index"]
        out += ms
    return out


def table_summary(maneuvers):
    """The Table IV/V statistics of scored maneuvers (keys of ``table4.json``)."""
    s = metrics.summarize(maneuvers)
    return {"n": s["n_maneuvers"], "n_settled": s["n_settled"],
            "settled_fraction": s["settled_fraction"], "settling_ms": s["settling_ms"],
            "ess_um": s["ess_um"]}


def mean_settling_ratio(nominal, perturbed):
    """Mean settling time of the perturbed plant over the nominal's (the robustness claim);
    ``None`` if either has no settled trial."""
    nm, pm = nominal["settling_ms"]["mean"], perturbed["settling_ms"]["mean"]
    return None if nm is None or pm is None else pm / nm


def tf_of_maneuvers(cfg, targets, initial_counts):
    """tf (ms) the core's tf table gives each maneuver: by the largest displacement from the
    previous target (the reference ends exactly there), as :class:`gen.model.IntModel` picks it."""
    design = derive(cfg)
    prev = list(initial_counts)
    out = []
    for t in targets:
        dmax = max(abs(int(a) - int(round(b))) for a, b in zip(t, prev))
        out.append(design.tf_segment(dmax).tf_s * 1e3)
        prev = list(t)
    return out


def _rtl_vs_float(rtl_recs, flt_recs, rtl_m, flt_m, gain):
    d_true = max(float(np.abs(a["true"] - b["true"]).max()) for a, b in zip(rtl_recs, flt_recs))
    d_u = max(float(np.abs(a["u"].astype(float) - b["u"].astype(float)).max())
              for a, b in zip(rtl_recs, flt_recs))
    both = [(a["settling_ms"], b["settling_ms"]) for a, b in zip(rtl_m, flt_m)
            if a["settled"] and b["settled"]]
    diff = np.array([a - b for a, b in both]) if both else np.zeros(0)
    return {
        "max_true_position_diff_um": d_true / gain,
        "max_voltage_diff_volts": d_u,
        "n_both_settled": len(both),
        "n_settled_status_differs": sum(a["settled"] != b["settled"]
                                        for a, b in zip(rtl_m, flt_m)),
        "settling_diff_ms": None if not len(diff) else {
            "mean": float(diff.mean()), "mean_abs": float(np.abs(diff).mean()),
            "max_abs": float(np.abs(diff).max())},
    }


def _compact(m, tf_ms=None):
    out = {"index": m["index"], "chunk": m["chunk"], "start_tick": m["start_tick"],
           "targets_counts": [int(x) for x in m["targets_counts"]], "settled": m["settled"],
           "settling_ms": m["settling_ms"], "channel_settling_ms": m["channel_settling_ms"],
           "ess_um": m["ess_um"], "steady_entry_tick": m["steady_entry_tick"]}
    if tf_ms is not None:
        out["tf_ms"] = tf_ms
    return out


def analyse(spec, run, float_run=None):
    """Everything the JSON and the report need from one run (and its float twin)."""
    cfg = spec.cfg
    recs = run["chunks"]
    meas = score_records(recs, cfg, "meas")
    true = score_records(recs, cfg, "true")
    last = score_records(recs, cfg, "meas", entry_rule="last")
    initial = [float(CENTRE_COUNTS)] * cfg.channels
    tf_ms = tf_of_maneuvers(cfg, spec.targets_counts, initial)
    infos = [r["info"] for r in recs]
    out = {
        **table_summary(meas),
        "true_position": table_summary(true),
        "entry_rule_last": table_summary(last),
        "tf_ms": {"mean": float(np.mean(tf_ms)), "values_ms": sorted(set(tf_ms))},
        "controller": spec.controller,
        # Chunks run with --check (the key ignores the check, so a resumed run may mix).
        "intmodel_checked_chunks": [i["index"] for i in infos if i["mismatches"] is not None],
        "rtl_vs_intmodel_mismatches": sum(i["mismatches"] for i in infos
                                          if i["mismatches"] is not None),
        "loop_violation_um": max(i["loop_violation_m"] for i in infos) * 1e6,
        "loop_wall_s_sum": sum(i["wall_s"] for i in infos),
        "ticks": sum(i["ticks"] for i in infos),
        "trace_sha256": [i["trace_sha256"] for i in infos],
        "maneuvers": [_compact(m, tf) for m, tf in zip(meas, tf_ms)],
        "true_maneuvers": [_compact(m) for m in true],
    }
    if float_run is not None:
        fm = score_records(float_run["chunks"], cfg, "meas")
        ft = score_records(float_run["chunks"], cfg, "true")
        out["float"] = {**table_summary(fm), "true_position": table_summary(ft),
                        "loop_wall_s_sum": sum(r["info"]["wall_s"] for r in float_run["chunks"]),
                        "maneuvers": [_compact(m) for m in fm]}
        out["rtl_vs_float"] = _rtl_vs_float(recs, float_run["chunks"], meas, fm,
                                            cfg.sensor_gain_counts_per_um)
    return out

