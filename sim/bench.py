"""Speed of the closed loop (``make bench``): real-time factor with the RTL at the true tick.

``python -m sim.bench --out build/reports`` writes ``bench.md`` and ``bench.json``. It measures,
per control tick (48 us of plant time, 2,400 clock cycles at 50 MHz), median over ``--repeats``
runs of ``--ticks`` ticks of the Fig. 9 scenario's first maneuver:

- the verilated core alone (native harness, no plant): the bare core with its ticks strobed
  back to back (latency + 1 cycles each, as ``make cosim`` and the experiments run it), and
  the standalone top at the true 2,400 cycles per tick for reference;
- the plant alone (``Plant.step``), in process and over the socket bridge;
- the float ADRC closing the loop (no simulator);
- the RTL closing the loop: strobed core + in-process plant, + socket plant, and the
  standalone top + in-process plant;
- the plant's own cost (MuJoCo's substeps alone, no sensor model, no Python around it), the
  reduced manipulator model's (:mod:`sim.plant.reduced`: its native substeps alone, its
  ``Plant.step``, and the strobed RTL closing the loop around it) and the batched plant
  (:class:`sim.plant.batch.BatchPlant`, ``--batch`` trials, 1 and 2 threads);
- the batched loop (:func:`sim.loop.run_batch_loop`) per trial-tick: ``--batch`` strobed cores
  in one harness stepped in one call (:class:`sim.rtl.harness.VerilatorCores`) + the batched
  plant on one thread, and the same with one :class:`~sim.rtl.harness.VerilatorCore` per
  trial (a ctypes call each); the float twins the same two ways, as one model on arrays
  (:class:`sim.loop.FloatModels`, what the experiments run) and one
  :class:`~gen.model.FloatModel` per trial;
- the native loop (:mod:`sim.native`: the core and the plant stepped in one native call per
  block of ticks) with each plant, and its two parts alone natively on its own run (the
  core fed its recorded sensors, the physics holding its recorded voltages); its cost per
  tick over the
  sum of its two parts alone (the strobed RTL, the physics' substeps), and its trace against
  the Python loop's on the same run; and the batched loop natively (``--batch`` cores in one
  harness + the batched plant of each model, per trial-tick).

The per-tick split (RTL, plant, sensor model, Python overhead) of the single loop comes from
the components timed alone (RTL = the core alone; plant = MuJoCo alone; sensor model =
``Plant.step`` minus MuJoCo alone; overhead = the rest of the loop's time); that of the
batched loop from timers inside it (time in the controllers, in ``Batch.step``, in the
vectorised sensor model; overhead = the rest). Both are divided by the plant's own cost per
tick: the loop's distance from the physical limit.

Wall and CPU time are both reported: the machines are shared, and under load the wall figure
mostly measures the other jobs.

RTF = simulated seconds per wall second (0.1 = ten wall seconds per simulated second).
No IntModel check and no FST in these runs (``make cosim`` does both).
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import statistics
import time

import mujoco
import numpy as np

from gen import cli
from gen.config import preset
from gen.design import derive
from gen.model import FloatModel, IntModel
from sim.loop import (
    FloatModels,
    OutputScale,
    fig9_maneuvers,
    loop_plant_config,
    run_batch_loop,
    run_loop,
)
from sim.native import (
    core_replay_native,
    loop_ctrls,
    physics_replay_native,
    run_native_batch_loop,
    run_native_loop,
)
from sim.plant import CENTRE_COUNTS, BatchPlant, Plant, spawn_plant_server
from sim.rtl import VerilatorCore, VerilatorCores, build_harness, prepare_rtl


def _median_us(fn, ticks, repeats):
    """Median wall and CPU (this process, all threads) microseconds per tick."""
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append((time.perf_counter() - t0) / ticks * 1e6)
        cpu.append((time.process_time() - c0) / ticks * 1e6)
    return statistics.median(wall), wall, statistics.median(cpu)


MUJOCO_ROW = "MuJoCo substeps alone (the plant's own cost)"
REDUCED_ROW = "reduced manipulator model's substeps alone (native step, the reduced plant's cost)"
SINGLE_ROW = "RTL (harness, ticks strobed) + in-process plant"
CORE_ROW = "verilated core alone (harness, ticks strobed, no plant)"
PLANT_ROW = "Plant.step alone (in process)"
#: The native loop's parts alone, natively, on its own run: "<part> alone, native, ... (<model>)".
NATIVE_CORE_ROW = "verilated core alone, native, fed the native loop's recorded sensors"
NATIVE_PHYSICS_ROW = "substeps alone, native, holding the native loop's recorded voltages"
NATIVE_ROW = "native loop: RTL (ticks strobed) + MuJoCo plant, one call per 2,000 ticks"
NATIVE_REDUCED_ROW = ("native loop: RTL (ticks strobed) + reduced manipulator model, one call "
                      "per 2,000 ticks")


def _split(rows, splits, trial_ticks, batch_row):
    """Per-tick split of the single and the batched loop (see the module docstring).

    ``single`` from wall medians, ``single_cpu`` from CPU medians of the same rows (on a
    loaded machine the CPU figures are the steadier ones); ``batched`` from the wall timers
    inside the median batched run, with that row's CPU total as ``total_cpu``.
    """
    def single_of(i):
        plant_us = rows[MUJOCO_ROW][i]
        d = {"rtl": rows[CORE_ROW][i], "plant": plant_us,
             "sensor model": rows[PLANT_ROW][i] - plant_us, "total": rows[SINGLE_ROW][i]}
        d["python overhead"] = d["total"] - d["rtl"] - d["plant"] - d["sensor model"]
        d["ratio_to_plant"] = d["total"] / plant_us
        return d
    median = sorted(splits, key=lambda s: s["total"])[len(splits) // 2]
    batched = {k: v / trial_ticks * 1e6 for k, v in median.items()}
    batched["python overhead"] = (batched["total"] - batched["rtl"] - batched["plant"]
                                  - batched["sensor model"])
    batched["ratio_to_plant"] = batched["total"] / rows[MUJOCO_ROW][0]
    batched["total_cpu"] = rows[batch_row][2]
    batched["ratio_to_plant_cpu"] = rows[batch_row][2] / rows[MUJOCO_ROW][2]
    return {"single": single_of(0), "single_cpu": single_of(2), "batched": batched,
            "plant_own_us": rows[MUJOCO_ROW][0], "plant_own_cpu_us": rows[MUJOCO_ROW][2]}


def _native_ratios(rows, trace_equal):
    """The native loop's cost per tick over the sum of its two parts timed alone, for each
    plant and both clocks (wall, CPU): the parts as the Python loop meets them (the core
    through a ctypes call per tick, the physics through one call per tick, on the parts'
    own workloads: fixed sensors, constant voltages), and the parts natively on the loop's
    own run (its recorded sensors and voltages)."""
    out = {}
    for plant, loop_row, physics_row in (("manipulator", NATIVE_ROW, MUJOCO_ROW),
                                         ("manipulator_reduced", NATIVE_REDUCED_ROW,
                                          REDUCED_ROW)):
        d = {"trace_equals_python_loop": trace_equal[plant]}
        for clock, i in (("wall", 0), ("cpu", 2)):
            loop, physics = rows[loop_row][i], rows[physics_row][i]
            rtl_native = rows[f"{NATIVE_CORE_ROW} ({plant})"][i]
            physics_native = rows[f"{NATIVE_PHYSICS_ROW} ({plant})"][i]
            d[clock] = {"loop_us": loop, "rtl_us": rows[CORE_ROW][i], "physics_us": physics,
                        "rtl_native_us": rtl_native, "physics_native_us": physics_native,
                        "ratio": loop / (rows[CORE_ROW][i] + physics),
                        "ratio_native_parts": loop / (rtl_native + physics_native)}
        out[plant] = d
    return out


def _native_lines(native):
    """bench.md's section on the native loop."""
    lines = ["## The native loop against its two parts", "",
             "Its cost per tick over the sum of the strobed RTL alone and the physics' "
             "substeps alone (MuJoCo's, or the reduced model's C step), timed in the same "
             "sitting: as the Python loop meets them (RTL: a ctypes call per tick with fixed "
             "sensors; physics: one call per tick, constant voltages), and natively on the "
             "native loop's own run (its recorded sensors and voltages: the same work as in "
             "the loop).", "",
             "| plant | clock | loop us/tick | RTL alone | physics alone | loop / (RTL + "
             "physics) | RTL alone, native, its run | physics alone, native, its run | loop / "
             "(native parts) | trace = Python loop's |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---|"]
    for plant, d in native.items():
        for clock in ("wall", "cpu"):
            c = d[clock]
            lines.append(f"| {plant} | {clock} | {c['loop_us']:.1f} | {c['rtl_us']:.1f} | "
                         f"{c['physics_us']:.1f} | {c['ratio']:.3f} | "
                         f"{c['rtl_native_us']:.1f} | {c['physics_native_us']:.1f} | "
                         f"{c['ratio_native_parts']:.3f} | "
                         f"{'yes' if d['trace_equals_python_loop'] else 'NO'} |")
    return lines + [""]


def _native_sitting(args, out, prov, lib, manifest, plant_cfg, maneuvers, scale):
    """``--native-only``: per plant, the native loop, its two parts alone natively on its
    own run, and the Python loop, timed round by round (each round runs every row once, so
    that the machine's load drifts over all rows alike); minimum and median per row."""
    cfg, n = preset("simulation"), args.ticks
    jobs, runs = {}, {}
    for config in (plant_cfg, dataclasses.replace(plant_cfg, model="manipulator_reduced")):
        model = config.model
        with VerilatorCore(lib, manifest) as core:
            runs[model] = res = run_native_loop(core, Plant(config), maneuvers, n, scale,
                                                cfg=cfg)
        ctrls, steps = loop_ctrls(Plant(config), res["u"])

        def loop(config=config):
            with VerilatorCore(lib, manifest) as core:
                run_native_loop(core, Plant(config), maneuvers, n, scale, cfg=cfg)

        def rtl(res=res):
            with VerilatorCore(lib, manifest) as core:
                core_replay_native(core, res["meas"], maneuvers)

        def physics(config=config, ctrls=ctrls, steps=steps):
            physics_replay_native(Plant(config), ctrls, steps)

        def python(config=config, model=model):
            with VerilatorCore(lib, manifest) as core:
                runs[model + "/python"] = run_loop(core, Plant(config), maneuvers, n, scale,
                                                   cfg=cfg)
        jobs.update({(model, "loop"): loop, (model, "rtl"): rtl, (model, "physics"): physics,
                     (model, "python loop"): python})
    times = {key: {"wall": [], "cpu": []} for key in jobs}
    for _ in range(args.repeats):
        for key, fn in jobs.items():
            t0, c0 = time.perf_counter(), time.process_time()
            fn()
            times[key]["wall"].append((time.perf_counter() - t0) / n * 1e6)
            times[key]["cpu"].append((time.process_time() - c0) / n * 1e6)
    load = os.getloadavg()
    result = {"ticks_per_run": n, "repeats": args.repeats, "load_average_1_5_15": list(load),
              "rows_us_per_tick": {f"{m} {part}": t for (m, part), t in times.items()},
              "provenance": prov}
    lines = ["# The native loop against its two parts", "",
             f"{args.repeats} rounds of {n} ticks (Fig. 9's first maneuver); each round runs "
             f"every row once. Parts natively on the native loop's own run: the core fed its "
             f"recorded sensors, the physics' substeps holding its recorded voltages. Load "
             f"average {load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f} at the end, {os.cpu_count()} "
             f"cores (shared).", "",
             "| plant | statistic | clock | native loop | RTL alone | physics alone | loop / "
             "(RTL + physics) | Python loop | trace equal |", "|---|---|---|---:|---:|---:|---:|"
             "---:|---|"]
    for model in ("manipulator", "manipulator_reduced"):
        equal = runs[model]["trace_sha256"] == runs[model + "/python"]["trace_sha256"]
        result[f"{model} trace_equals_python_loop"] = equal
        for stat, fn in (("min", min), ("median", statistics.median)):
            for clock in ("cpu", "wall"):
                v = {part: fn(times[(model, part)][clock])
                     for part in ("loop", "rtl", "physics", "python loop")}
                ratio = v["loop"] / (v["rtl"] + v["physics"])
                result[f"{model} {stat} {clock} ratio"] = ratio
                lines.append(f"| {model} | {stat} | {clock} | {v['loop']:.1f} | {v['rtl']:.1f} "
                             f"| {v['physics']:.1f} | {ratio:.3f} | {v['python loop']:.1f} | "
                             f"{'yes' if equal else 'NO'} |")
    (out / "bench_native.json").write_text(json.dumps(result, indent=2))
    (out / "bench_native.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


def build_parser():
    ap = cli.Parser(prog="python -m sim.bench", description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="build/reports", type=cli.output_dir())
    ap.add_argument("--ticks", type=cli.int_range(100, 1_000_000, note=(
        "enough ticks for a maneuver; at most 48 s of plant time, a bound against a typo")),
                    default=3000, help="ticks of each timed run")
    ap.add_argument("--repeats", type=cli.int_range(1, 100, note=(
        "the median of a hundred runs is as good as it gets; a bound against a typo")),
                    default=5,
                    help="timed runs of each row (the median counts)")
    ap.add_argument("--native-only", action="store_true",
                    help="only the native loop against its two parts, the runs interleaved "
                         "round by round (bench_native.md: minimum and median of --repeats)")
    ap.add_argument("--batch", type=cli.int_range(2, 256, note="a batch of one is no batch"),
                    default=8, help="trials of the batched rows")
    return ap


def main(argv=None):
    return cli.run(build_parser(), _main, argv, with_provenance=True)


def _main(args, prov):
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = preset("simulation")
    T = cfg.period_s
    n = args.ticks
    maneuvers = fig9_maneuvers(cfg, ticks_per_maneuver=n, lead_ticks=50)[:1]
    plant_cfg = loop_plant_config(cfg, seed=0)
    # The bare core (tick in), its ticks strobed back to back as make cosim and the
    # experiments run it; the standalone top at the true 2,400 cycles for one reference row.
    verilog, manifest = prepare_rtl(cfg, None, out / "bench_build", bare=True)
    lib = build_harness(verilog, manifest, out / "bench_build", pgo=True)
    timed_verilog, timed_manifest = prepare_rtl(cfg, None, out / "bench_build")
    timed_lib = build_harness(timed_verilog, timed_manifest, out / "bench_build", pgo=True)
    scale = OutputScale.of_int(derive(cfg))
    if args.native_only:
        return _native_sitting(args, out, prov, lib, manifest, plant_cfg, maneuvers, scale)
    rows = {}

    def core_only(lib, manifest):
        def run():
            with VerilatorCore(lib, manifest) as core:
                ys = [CENTRE_COUNTS] * 3
                for k in range(n):
                    if k == 50:
                        core.request_start(list(maneuvers[0].targets_counts))
                    core.tick(ys)
        return run
    rows[CORE_ROW] = _median_us(core_only(lib, manifest), n, args.repeats)

    rows["verilated standalone top alone (harness, 2400 cycles/tick, no plant)"] = _median_us(
        core_only(timed_lib, timed_manifest), n, args.repeats)

    def plant_only():
        p = Plant(plant_cfg)
        for _ in range(n):
            p.step([0.5, -0.5, 0.2])
    rows[PLANT_ROW] = _median_us(plant_only, n, args.repeats)

    def plant_socket():
        with spawn_plant_server(plant_cfg) as p:
            for _ in range(n):
                p.step([0.5, -0.5, 0.2])

    def mujoco_only():
        p = Plant(plant_cfg)
        p.data.ctrl[:] = [0.5, -0.5, 0.2]
        for _ in range(n):
            mujoco.mj_step(p.model, p.data, plant_cfg.substeps)
    rows[MUJOCO_ROW] = _median_us(mujoco_only, n, args.repeats)

    # The reduced manipulator (sim.plant.reduced; not the published results' plant): its own
    # substeps alone, as the MuJoCo row's, and its whole Plant.step.
    reduced_cfg = dataclasses.replace(plant_cfg, model="manipulator_reduced")

    def reduced_only():
        p = Plant(reduced_cfg)
        p._ctrl_groups[:] = [0.5, -0.5, 0.2]
        for _ in range(n):
            p._lib.rp_tick(*p._tick_args)
    rows[REDUCED_ROW] = _median_us(reduced_only, n, args.repeats)

    def reduced_plant_only():
        p = Plant(reduced_cfg)
        for _ in range(n):
            p.step([0.5, -0.5, 0.2])
    rows["Plant.step alone, reduced manipulator model (in-process)"] = _median_us(
        reduced_plant_only, n, args.repeats)
    nb = args.batch
    batch_cfgs = [dataclasses.replace(plant_cfg, seed=i) for i in range(nb)]
    for threads in (1, 2):
        def batch_plant_only(threads=threads):
            bp = BatchPlant(batch_cfgs, nthread=threads)
            volts = np.tile([0.5, -0.5, 0.2], (nb, 1))
            for _ in range(n):
                bp.step(volts)
        rows[f"BatchPlant.step alone, per trial-tick ({nb} trials, {threads} thread(s))"] = \
            _median_us(batch_plant_only, n * nb, args.repeats)

    rows["RemotePlant.step alone (socket)"] = _median_us(plant_socket, n, args.repeats)

    def float_loop():
        run_loop(FloatModel(cfg), Plant(plant_cfg), maneuvers, n, cfg=cfg)
    rows["float ADRC + in-process plant"] = _median_us(float_loop, n, args.repeats)

    def rtl_loop(transport):
        def run():
            with VerilatorCore(lib, manifest) as core:
                if transport == "inproc":
                    run_loop(core, Plant(plant_cfg), maneuvers, n, scale, cfg=cfg)
                else:
                    with spawn_plant_server(plant_cfg) as p:
                        run_loop(core, p, maneuvers, n, scale, cfg=cfg)
        return run
    rows[SINGLE_ROW] = _median_us(rtl_loop("inproc"), n, args.repeats)

    def rtl_reduced_loop():
        with VerilatorCore(lib, manifest) as core:
            run_loop(core, Plant(reduced_cfg), maneuvers, n, scale, cfg=cfg)
    rows["RTL (harness, ticks strobed) + reduced manipulator model (in-process)"] = _median_us(
        rtl_reduced_loop, n, args.repeats)

    runs = {}

    def native_loop(plant_config):
        def run():
            with VerilatorCore(lib, manifest) as core:
                runs[plant_config.model] = run_native_loop(core, Plant(plant_config), maneuvers,
                                                           n, scale, cfg=cfg)
        return run
    rows[NATIVE_ROW] = _median_us(native_loop(plant_cfg), n, args.repeats)
    rows[NATIVE_REDUCED_ROW] = _median_us(native_loop(reduced_cfg), n, args.repeats)
    # Its two parts alone on its own run, natively: the core fed the run's sensors, the
    # physics holding the run's voltages (each substep group's, as the plant derives them).
    for config in (plant_cfg, reduced_cfg):
        res = runs[config.model]
        ctrls, steps = loop_ctrls(Plant(config), res["u"])

        def core_run(res=res):
            with VerilatorCore(lib, manifest) as core:
                core_replay_native(core, res["meas"], maneuvers)

        def physics_run(config=config, ctrls=ctrls, steps=steps):
            physics_replay_native(Plant(config), ctrls, steps)
        rows[f"{NATIVE_CORE_ROW} ({config.model})"] = _median_us(core_run, n, args.repeats)
        rows[f"{NATIVE_PHYSICS_ROW} ({config.model})"] = _median_us(physics_run, n,
                                                                     args.repeats)
    rows["RTL (harness, ticks strobed) + socket plant"] = _median_us(rtl_loop("socket"), n,
                                                                     args.repeats)

    def rtl_timed_loop():
        with VerilatorCore(timed_lib, timed_manifest) as core:
            run_loop(core, Plant(plant_cfg), maneuvers, n, scale, cfg=cfg)
    rows["RTL (harness, standalone top, 2400 cycles/tick) + in-process plant"] = _median_us(
        rtl_timed_loop, n, args.repeats)

    splits = []

    def rtl_batch_loop(one_harness):
        def run():
            bp = BatchPlant(batch_cfgs, nthread=1)
            if one_harness:
                with VerilatorCores(lib, manifest, nb) as cores:
                    res = run_batch_loop(cores, bp, [maneuvers] * nb, n, scale, cfg=cfg)
            else:
                cores = [VerilatorCore(lib, manifest) for _ in range(nb)]
                try:
                    res = run_batch_loop(cores, bp, [maneuvers] * nb, n, scale, cfg=cfg)
                finally:
                    for c in cores:
                        c.close()
            if one_harness:
                splits.append({"rtl": sum(r["wall_controller_s"] for r in res),
                               "plant": bp.wall_mujoco_s, "sensor model": bp.wall_sensor_s,
                               "total": sum(r["wall_s"] for r in res)})
        return run
    batch_row = (f"batched loop: {nb} cores in one harness (one call per tick) + BatchPlant "
                 f"(1 thread), per trial-tick")
    rows[batch_row] = _median_us(rtl_batch_loop(True), n * nb, args.repeats)
    rows[f"batched loop: {nb} VerilatorCore objects (a call each) + BatchPlant (1 thread), "
         f"per trial-tick"] = _median_us(rtl_batch_loop(False), n * nb, args.repeats)

    def native_batch_loop(configs):
        def run():
            with VerilatorCores(lib, manifest, nb) as cores:
                run_native_batch_loop(cores, BatchPlant(configs, nthread=1), [maneuvers] * nb,
                                      n, scale, cfg=cfg)
        return run
    rows[f"native batched loop: {nb} cores in one harness + MuJoCo (one mjData per trial, one "
         f"thread), per trial-tick"] = _median_us(native_batch_loop(batch_cfgs), n * nb,
                                                  args.repeats)
    reduced_batch = [dataclasses.replace(c, model="manipulator_reduced") for c in batch_cfgs]
    rows[f"native batched loop: {nb} cores in one harness + reduced manipulator model, per "
         f"trial-tick"] = _median_us(native_batch_loop(reduced_batch), n * nb, args.repeats)

    def float_batch_loop(on_arrays):
        def run():
            controllers = (FloatModels(cfg, n_cores=nb) if on_arrays
                           else [FloatModel(cfg) for _ in range(nb)])
            run_batch_loop(controllers, BatchPlant(batch_cfgs, nthread=1), [maneuvers] * nb,
                           n, cfg=cfg)
        return run
    rows[f"batched loop: {nb} float twins as one model on arrays (FloatModels) + BatchPlant "
         f"(1 thread), per trial-tick"] = _median_us(float_batch_loop(True), n * nb,
                                                     args.repeats)
    rows[f"batched loop: {nb} FloatModel objects + BatchPlant (1 thread), per trial-tick"] = \
        _median_us(float_batch_loop(False), n * nb, args.repeats)

    # The profile-optimised build is the one timed: check it against the IntModel once; and
    # the native loop's traces against the Python loop's on the same runs.
    with VerilatorCore(lib, manifest) as core:
        checked = run_loop(core, Plant(plant_cfg), maneuvers, min(n, 1500), scale, cfg=cfg,
                           shadow=IntModel(cfg), raise_mismatch=False)
    native_equal = {}
    for config in (plant_cfg, reduced_cfg):
        with VerilatorCore(lib, manifest) as core:
            python = run_loop(core, Plant(config), maneuvers, n, scale, cfg=cfg)
        native_equal[config.model] = python["trace_sha256"] == runs[config.model]["trace_sha256"]
    core_us = rows[CORE_ROW][0]
    load = os.getloadavg()
    result = {
        "ticks_per_run": n, "repeats": args.repeats, "tick_us": T * 1e6,
        "cycles_per_tick": cfg.tick_cycles,
        "cycles_per_strobed_tick": manifest["latency_cycles"] + 1,
        "verilated_cycles_per_s": (manifest["latency_cycles"] + 1) / (core_us * 1e-6),
        "load_average_1_5_15": list(load),
        "cpu_count": os.cpu_count(),
        "harness_build": "profile-guided (gcc -fprofile-use), untraced",
        "bit_exact_check": {"ticks": checked["ticks"], "mismatches": checked["mismatches"]},
        "rows": {k: {"median_us_per_tick": v[0], "rtf": T * 1e6 / v[0],
                     "runs_us_per_tick": v[1], "median_cpu_us_per_tick": v[2],
                     "rtf_cpu": T * 1e6 / v[2] if v[2] > 0 else None}
                 for k, v in rows.items()},
    }
    result["split_us_per_tick"] = split = _split(rows, splits, n * nb, batch_row)
    result["native_loop"] = native = _native_ratios(rows, native_equal)
    result["provenance"] = prov
    (out / "bench.json").write_text(json.dumps(result, indent=2))
    lines = ["# Closed-loop speed", "",
             f"Median of {args.repeats} runs of {n} ticks each; one tick = {T * 1e6:.0f} us of "
             f"plant time = {cfg.tick_cycles} clock cycles at 50 MHz (the bare core's ticks are "
             f"strobed: {manifest['latency_cycles'] + 1} cycles each). RTF = simulated s per "
             f"wall s.",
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
              "", f"The verilated bare core alone runs {result['verilated_cycles_per_s'] / 1e6:.2f}"
              f"M cycles/s ({result['cycles_per_strobed_tick']} cycles per strobed tick).",
              "", f"Batched loop (one process, MuJoCo on 1 thread: one core): "
              f"{T * 1e6 / rows[batch_row][0]:.2f} trial-seconds per wall second per core "
              f"(RTF per core; CPU {T * 1e6 / rows[batch_row][2]:.2f}).", "",
              "## Per tick: where the loop's time goes", "",
              "Single loop: components timed alone (RTL = the core alone, plant = MuJoCo's "
              "substeps alone, sensor model = Plant.step minus MuJoCo alone, Python overhead = "
              "the rest of the loop). Batched loop: timers inside it, per trial-tick (median "
              "run). Ratio = the loop's time over the plant's own cost (MuJoCo alone).", "",
              "| us per tick | single loop, wall | single loop, CPU | batched loop, wall "
              "(per trial-tick) |", "|---|---:|---:|---:|"]
    sw, sc, bw = split["single"], split["single_cpu"], split["batched"]
    for part in ("rtl", "plant", "sensor model", "python overhead", "total"):
        lines.append(f"| {part} | {sw[part]:.1f} | {sc[part]:.1f} | {bw[part]:.1f} |")
    lines += [f"| total, CPU | | {sc['total']:.1f} | {bw['total_cpu']:.1f} |",
              f"| ratio to the plant's own cost (wall) | {sw['ratio_to_plant']:.2f} | | "
              f"{bw['ratio_to_plant']:.2f} |",
              f"| ratio to the plant's own cost (CPU) | | {sc['ratio_to_plant']:.2f} | "
              f"{bw['ratio_to_plant_cpu']:.2f} |", ""]
    lines += _native_lines(native)
    (out / "bench.md").write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
