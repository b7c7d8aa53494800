"""Runs of the closed loop: the RTL through the native Verilator harness, the RTL under cocotb
(HDL clock), or the float ADRC, each against a plant (in process or behind the socket bridge).
The command line around them is :mod:`sim.cosim`; the experiments call them per chunk.
"""

from __future__ import annotations

import dataclasses
import pathlib

from gen.design import derive
from gen.model import FloatModel, IntModel
from sim.loop import OutputScale, check_plant_latency, replay_check, run_loop
from sim.native import NativeUnavailable, fallback_note, native_loop_supported, run_native_loop
from sim.plant import Plant, PlantConfig, spawn_plant_server
from sim.rtl import VerilatorCore, build_harness, prepare_rtl, run_cocotb, write_clock_wrapper

__all__ = ["make_plant", "run_harness", "replay_intmodel", "run_float", "run_cocotb_loop"]


@dataclasses.dataclass
class _Transport:
    plant: object
    close: object


def make_plant(plant_cfg: PlantConfig, transport: str, *, timeout_s: float = 3.0):
    """The plant in process (``"inproc"``) or in a server process (``"socket"``).

    Returns ``(plant, close)``; call ``close()`` when done.
    """
    if transport == "inproc":
        return Plant(plant_cfg), (lambda: None)
    if transport == "socket":
        ctx = spawn_plant_server(plant_cfg, timeout_s=timeout_s)
        plant = ctx.__enter__()
        return plant, (lambda: ctx.__exit__(None, None, None))
    raise ValueError(f"transport = {transport!r} must be 'inproc' or 'socket'")


class _TracedCore:
    """Forwards to a VerilatorCore and dumps FST over ticks [first, last)."""

    def __init__(self, core, path, first, last):
        self.core, self.path, self.first, self.last, self.k = core, path, first, last, 0

    def request_start(self, targets):
        self.core.request_start(targets)

    def idle_async(self):
        self.core.idle_async()

    def tick(self, sensors):
        if self.path is not None and self.k == self.first:
            self.core.trace(self.path)
        out = self.core.tick(sensors)
        self.k += 1
        if self.path is not None and self.k == self.last:
            self.core.trace(None)
        return out


def run_harness(cfg, plant, maneuvers, n_ticks, build_root, *, check=True, fst_path=None,
                fst_ticks=(0, 0), overlap=False, progress=None, tick_divider=None, pgo=False,
                strobe=True, log=print, core=None, native=True):
    """The RTL through the native Verilator harness in the loop; returns the loop results.

    With ``native`` (and no ``fst_path``, no ``overlap``, an in-process plant) the ticks run
    in native code (:func:`sim.native.run_native_loop`, bit-identical to the Python loop);
    where it cannot run (no C compiler, say) the Python loop runs and ``log`` says why. The
    results' ``loop`` says which ran (``"native"`` or ``"python"``); ``check`` is then the
    IntModel replayed on the record after the loop instead of beside every tick (the same
    inputs, the same comparison).

    ``core`` (a :class:`gen.design_file.CoreOptions`; default the defaults) is how the core is
    built.

    With ``strobe`` (and no ``tick_divider``) the harness runs the bare core and strobes its
    ``tick`` back to back (latency + 1 cycles per tick); otherwise the standalone top with its
    timer of ``tick_divider`` cycles (default the true 2,400). The outputs are the same either
    way: the core's per-tick outputs do not depend on the tick spacing. With ``fst_path`` the
    traced build runs and dumps ticks ``[fst_ticks[0], fst_ticks[1])``; ``pgo`` selects the
    profile-optimised untraced build.
    """
    bare = strobe and tick_divider is None
    verilog, manifest = prepare_rtl(cfg, tick_divider, build_root, bare=bare, core=core)
    lib = build_harness(verilog, manifest, build_root, trace=fst_path is not None,
                        pgo=pgo and fst_path is None, log=log)
    check_plant_latency(plant.config, cfg, manifest["latency_cycles"])
    design = derive(cfg)
    with VerilatorCore(lib, manifest) as core:
        res = None
        if native and fst_path is None and not overlap:
            why = native_loop_supported(core, plant)
            try:
                if why is None:
                    res = run_native_loop(core, plant, maneuvers, n_ticks,
                                          OutputScale.of_int(design), cfg=cfg,
                                          shadow=IntModel(cfg, design) if check else None,
                                          progress=progress, raise_mismatch=False, log=log)
            except NativeUnavailable as exc:
                why = str(exc)
            if res is None:
                fallback_note(why, log)
        if res is None:
            ctl = _TracedCore(core, fst_path, *fst_ticks)
            res = run_loop(ctl, plant, maneuvers, n_ticks, OutputScale.of_int(design), cfg=cfg,
                           shadow=IntModel(cfg, design) if check else None, progress=progress,
                           overlap=overlap, raise_mismatch=False)
        res["loop"] = "native" if res.get("native_loop") else "python"
        res["cycles"] = core.cycles
        res["tick_divider"] = core.tick_divider
    return res


def replay_intmodel(cfg, record) -> dict:
    """:func:`sim.loop.replay_check` of an RTL run's ``record`` against a fresh IntModel
    (a top-level function, so that a second process can run it)."""
    design = derive(cfg)
    return replay_check(IntModel(cfg, design), record, OutputScale.of_int(design))


def run_float(cfg, plant, maneuvers, n_ticks, *, progress=None):
    """The float ADRC in the same loop (plain Python, no simulator)."""
    return run_loop(FloatModel(cfg), plant, maneuvers, n_ticks, OutputScale(), cfg=cfg,
                    progress=progress)


def run_cocotb_loop(sim, cfg, plant_cfg, transport, maneuvers, n_ticks, build_dir, *,
                    tick_divider, check=True, plant_timeout_s=3.0, kill_plant_at_tick=None):
    """The RTL under cocotb (Icarus or Verilator, HDL clock) in the loop.

    Returns the cocotb module's results (facts as JSON, the record in ``record.npz`` in
    ``build_dir``).
    """
    plant_cfg.check_controller(cfg)   # before the build; the loop in cocotb checks it again
    build_dir = pathlib.Path(build_dir)
    verilog, manifest = prepare_rtl(cfg, tick_divider, build_dir.parent)
    check_plant_latency(plant_cfg, cfg, manifest["latency_cycles"])
    top = build_dir / "adrc_core_tb.v"
    build_dir.mkdir(parents=True, exist_ok=True)
    # Rewrite the wrapper only when it changes: a fresh timestamp would force a rebuild.
    tmp = build_dir / "adrc_core_tb.v.new"
    write_clock_wrapper(manifest["ports"], "adrc_core", tmp)
    if top.exists() and top.read_text() == tmp.read_text():
        tmp.unlink()
    else:
        tmp.replace(top)
    args = {"cfg": cfg.to_dict(), "plant": dataclasses.asdict(plant_cfg), "transport": transport,
            "maneuvers": [[m.start_tick, list(m.targets_counts)] for m in maneuvers],
            "ticks": n_ticks, "check": check, "plant_timeout_s": plant_timeout_s,
            "kill_plant_at_tick": kill_plant_at_tick}
    # The HDL clock (an `always #10`) needs Verilator's timing support, which needs C++20.
    build_args = ("--timing", "-CFLAGS", "-std=c++20") if sim == "verilator" else ()
    # When the cocotb test fails (e.g. the plant died) the module has written why to
    # results.json first; hand that back to the caller.
    return run_cocotb(sim, [verilog, top], "adrc_core_tb", "sim.cosim_tb", build_dir, args,
                      build_args=build_args, return_on_failure=True)
