"""The paper's section-VI experiments and our sweeps: published numbers (:mod:`~.paper`), metrics
(:mod:`~.metrics`, a public module read qualified: ``metrics.evaluate_maneuvers``), run specs,
runner (chunks, process pool or Dask), analysis, margins, robustness map, tuner and report;
``python -m sim.experiments``.

The door is lazy (:func:`gen.door.attach`): the runner imports Dask, which a user of the metrics
(:mod:`sim.cosim`) should not load, and ``python -m sim.experiments.reduced_plant`` is a program
that ``runpy`` must find not yet imported by its package.
"""

from gen import door

__getattr__, __dir__, __all__ = door.attach(__name__, submodules=["metrics"], attrs={
    "analysis": ["analyse"],
    "paper": ["PAPER_TABLE4", "PAPER_TABLE5"],
    "runner": ["EXECUTORS", "RTL_BUILD_ROOT", "ExperimentSpec", "open_executor",
               "run_experiments"],
    "specs": ["table4_specs", "table5_specs"],
})
