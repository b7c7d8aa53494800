"""The paper's section-VI experiments and our sweeps: published numbers, metrics, run specs,
runner (chunks, process pool), analysis and report; ``python -m sim.experiments``."""
