"""Fig. 9's plots (:func:`sim.cosim.plot_fig9`) on a synthetic run: every panel's file, a title
on each axis, the tracking-error panel with the settling band, RTL and float drawn apart."""

import numpy as np

from gen.config import preset
from sim.cosim import _fig9_panels, plot_fig9
from sim.experiments.metrics import DEFAULT_BAND_UM
from sim.plant import CENTRE_COUNTS


def _run(ticks=300, channels=3, offset_counts=0.0):
    t = np.arange(ticks)[:, None] * np.ones(channels)
    ref = CENTRE_COUNTS + 5460.0 * np.minimum(t / 100.0, 1.0)
    true = ref + 20.0 * np.sin(t / 7.0) + offset_counts
    return {"ticks": ticks, "start_ticks": [10, 150], "ref": ref, "true": true, "meas": true,
            "z1": true, "z2": np.gradient(true, axis=0), "z3": np.zeros_like(true),
            "u": np.sin(t / 5.0)}


def test_plot_fig9_writes_every_panel_with_titles(tmp_path, monkeypatch):
    import matplotlib.figure
    saved = []
    real_savefig = matplotlib.figure.Figure.savefig

    def savefig(fig, path, **kw):
        saved.append((str(path), [ax.get_title() for ax in fig.axes],
                      [ax.get_ylim() for ax in fig.axes],
                      [sum(len(line.get_xdata()) == 300 for line in ax.lines) for ax in fig.axes]))
        return real_savefig(fig, path, **kw)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", savefig)
    paths = plot_fig9(_run(), preset("simulation"), tmp_path, float_res=_run(offset_counts=1.0))
    names = sorted(p.name for p in paths)
    assert names == sorted(["fig9.png", "fig9_position.png", "fig9_error.png", "fig9_velocity.png",
                            "fig9_disturbance.png", "fig9_voltage.png",
                            "fig9_rtl_minus_float.png"])
    assert all(p.stat().st_size > 0 for p in paths)
    overview = next(s for s in saved if s[0].endswith("fig9.png"))
    assert len(overview[1]) == 6 and all(overview[1])
    error = next(s for s in saved if s[0].endswith("fig9_error.png"))
    assert "settling band" in error[1][0]
    assert error[2][0] == (-5 * DEFAULT_BAND_UM, 5 * DEFAULT_BAND_UM)
    assert error[3][0] == 6          # 3 channels x (RTL, float)


def test_without_float_there_is_no_difference_panel():
    assert [p[0] for p in _fig9_panels(preset("simulation"), False)] == \
        ["position", "error", "velocity", "disturbance", "voltage"]
