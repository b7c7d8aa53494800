"""The host tool's ``log.png`` (:func:`boards.host.tool.plot_log`) in the cosim's units: mm from
the stroke centre, mm/s, m/s^2 and V, with the logged counts on a second axis."""

import numpy as np

from boards.host.tool import plot_log
from gen.config import preset
from gen.design import derive
from hdl.io.logger import log_layout


def test_log_plot_is_in_mm_and_volts_with_counts_beside(tmp_path, monkeypatch):
    import matplotlib.figure
    seen = {}
    real_savefig = matplotlib.figure.Figure.savefig

    def savefig(fig, path, **kw):
        seen["axes"] = fig.axes
        seen["suptitle"] = fig.get_suptitle()
        return real_savefig(fig, path, **kw)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", savefig)
    cfg = preset("experiment")
    layout = log_layout(derive(cfg), variables=("y", "z2", "u"))
    per_mm = cfg.sensor_gain_counts_per_um * 1000.0
    entries = [{"y": 32768 + per_mm * k / 100, "z2": 2.0, "u": 1.5} for k in range(101)]
    path = plot_log(tmp_path / "log.png", entries, layout, cfg.period_s)
    assert path.stat().st_size > 0
    main = [ax for ax in seen["axes"] if ax.lines]
    assert [ax.get_ylabel() for ax in main] == ["mm", "mm/s", "V"]
    assert all(ax.get_title() for ax in main) and seen["suptitle"]
    y_mm = main[0].lines[0].get_ydata()
    assert np.allclose(y_mm, np.arange(101) / 100)                 # 0 to 1 mm above centre
    assert np.allclose(main[1].lines[0].get_ydata(), 2.0 / per_mm / cfg.period_s)
    assert np.allclose(main[2].lines[0].get_ydata(), 1.5)
    # The counts axes: one per counts variable (y, z2), none for u.
    assert [[c.get_ylabel() for c in ax.child_axes] for ax in main] == \
        [["counts"], ["counts/tick"], []]
