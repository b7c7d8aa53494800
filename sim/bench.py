"""Speed of the closed loop (``make bench``): real-time factor with the RTL at the true tick.

``python -m sim.bench --out build/reports`` writes ``bench.md`` and ``bench.json``. It measures,
per control tick (48 us of plant time, 2,400 clock cycles at 50 MHz), median over ``--repeats``
runs of ``--ticks`` ticks of the Fig. 9 scenario's first maneuver:

- the verilated core alone (native harness, no plant), giving cycles per second;
- the plant alone (``Plant.step``), in process and over the socket bridge;
- the float ADRC closing the loop (no simulator);
- the RTL closing the loop: harness + in-process plant, sequential and with the idle cycles
  clocked in a C++ thread while the plant steps (``overlap``), and harness + socket plant.

Wall and CPU time are both reported: the machines are shared, and under load the wall figure
mostly measures the other jobs.

RTF = simulated seconds per wall second (0.1 = ten wall seconds per simulated second).
No IntModel check and no FST in these runs (``make cosim`` does both).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import time

from gen.config import preset
from gen.design import derive
from gen.model import FloatModel, IntModel
from sim.loop import OutputScale, fig9_maneuvers, run_loop
from sim.plant import CENTRE_COUNTS, Plant, PlantConfig
from sim.plant.bridge import spawn_plant_server
from sim.rtl.cache import prepare_rtl
from sim.rtl.harness import VerilatorCore, build_harness


def _median_us(fn, ticks, repeats):
    """Median wall and CPU (this process, all threads) microseconds per tick."""
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append((time.perf_counter() - t0) / ticks * 1e6)
        cpu.append((time.process_time() - c0) / ticks * 1e6)
    return statistics.median(wall), wall, statistics.median(cpu)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="build/reports")
    ap.add_argument("--ticks", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = preset("simulation")
    T = cfg.period_s
    n = args.ticks
    maneuvers = fig9_maneuvers(cfg, ticks_per_maneuver=n, lead_ticks=50)[:1]
    plant_cfg = PlantConfig.for_controller(cfg, seed=0)
    verilog, manifest = prepare_rtl(cfg, None, out / "bench_build")
    lib = build_harness(verilog, manifest, out / "bench_build", pgo=True)
    scale = OutputScale.of_int(derive(cfg))
    rows = {}

    def core_only():
        with VerilatorCore(lib, manifest) as core:
            ys = [CENTRE_COUNTS] * 3
            for k in range(n):
                if k == 50:
                    core.request_start(list(maneuvers[0].targets_counts))
                core.tick(ys)
    rows["verilated core alone (harness, no plant)"] = _median_us(core_only, n, args.repeats)

    def plant_only():
        p = Plant(plant_cfg)
        for _ in range(n):
            p.step([0.5, -0.5, 0.2])
    rows["Plant.step alone (in process)"] = _median_us(plant_only, n, args.repeats)

    def plant_socket():
        with spawn_plant_server(plant_cfg) as p:
            for _ in range(n):
                p.step([0.5, -0.5, 0.2])
    rows["RemotePlant.step alone (socket)"] = _median_us(plant_socket, n, args.repeats)

    def float_loop():
        run_loop(FloatModel(cfg), Plant(plant_cfg), maneuvers, n, cfg=cfg)
    rows["float ADRC + in-process plant"] = _median_us(float_loop, n, args.repeats)

    def rtl_loop(overlap, transport):
        def run():
            with VerilatorCore(lib, manifest) as core:
                if transport == "inproc":
                    run_loop(core, Plant(plant_cfg), maneuvers, n, scale, cfg=cfg,
                             overlap=overlap)
                else:
                    with spawn_plant_server(plant_cfg) as p:
                        run_loop(core, p, maneuvers, n, scale, cfg=cfg, overlap=overlap)
        return run
    rows["RTL (harness, 2400 cycles/tick) + in-process plant"] = _median_us(
        rtl_loop(False, "inproc"), n, args.repeats)
    rows["RTL + in-process plant, idle cycles overlapped with the plant"] = _median_us(
        rtl_loop(True, "inproc"), n, args.repeats)
    rows["RTL + socket plant"] = _median_us(rtl_loop(False, "socket"), n, args.repeats)
    rows["RTL + socket plant, overlapped"] = _median_us(rtl_loop(True, "socket"), n,
                                                        args.repeats)

    # The profile-optimised build is the one timed: check it against the IntModel once.
    with VerilatorCore(lib, manifest) as core:
        checked = run_loop(core, Plant(plant_cfg), maneuvers, min(n, 1500), scale, cfg=cfg,
                           shadow=IntModel(cfg), raise_mismatch=False)
    core_us = rows["verilated core alone (harness, no plant)"][0]
    load = os.getloadavg()
    result = {
        "ticks_per_run": n, "repeats": args.repeats, "tick_us": T * 1e6,
        "cycles_per_tick": cfg.tick_cycles,
        "verilated_cycles_per_s": cfg.tick_cycles / (core_us * 1e-6),
        "load_average_1_5_15": list(load),
        "cpu_count": os.cpu_count(),
        "harness_build": "profile-guided (gcc -fprofile-use), untraced",
        "bit_exact_check": {"ticks": checked["ticks"], "mismatches": checked["mismatches"]},
        "rows": {k: {"median_us_per_tick": v[0], "rtf": T * 1e6 / v[0],
                     "runs_us_per_tick": v[1], "median_cpu_us_per_tick": v[2],
                     "rtf_cpu": T * 1e6 / v[2] if v[2] > 0 else None}
                 for k, v in rows.items()},
    }
    (out / "bench.json").write_text(json.dumps(result, indent=2))
    lines = ["# Closed-loop speed", "",
             f"Median of {args.repeats} runs of {n} ticks each; one tick = {T * 1e6:.0f} us of "
             f"plant time = {cfg.tick_cycles} clock cycles. RTF = simulated s per wall s.",
             f"Machine: {os.cpu_count()} cores, load average {load[0]:.2f} / {load[1]:.2f} / "
             f"{load[2]:.2f} at the end (shared with other jobs).", "",
             "Wall time is what a user waits; on a loaded machine it includes time the process "
             "waited for a core. CPU time is this process's (all its threads; not the socket "
             "plant server's, so the socket rows' CPU figures leave out the plant).", "",
             "| what | wall us/tick (median) | RTF (wall) | CPU us/tick (median) | RTF (CPU) |",
             "|---|---:|---:|---:|---:|"]
    for k, v in rows.items():
        lines.append(f"| {k} | {v[0]:.0f} | {T * 1e6 / v[0]:.3f} | {v[2]:.0f} | "
                     f"{T * 1e6 / v[2]:.3f} |")
    lines += ["", f"Harness build: profile-guided, untraced; checked against the IntModel over "
              f"{checked['ticks']} closed-loop ticks: {checked['mismatches']} mismatches.",
              "", f"The verilated core alone runs {result['verilated_cycles_per_s'] / 1e6:.2f}M "
              f"cycles/s.", ""]
    (out / "bench.md").write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
