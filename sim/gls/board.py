"""The board's netlist in the closed loop: the 1-channel board (:class:`hdl.board.BoardTop`)
synthesised for the iCE40 HX8K, on the board simulation's pins, against the RTL board.

The board is emitted as for the board simulation, with the log depth the area flow places on
the HX8K (:data:`boards.area.HX8K_LOG_DEPTH`), and synthesised with the area flow's Yosys
script (:func:`boards.area_flow.synthesise`, the gate-level flow's ``write_verilog`` lines
appended, as for the core's netlists). The netlist (top module ``adrc_board``, the board's
pins) is built into the board simulation's native harness (:func:`sim.rtl.build_board_harness`
with ``netlist=``: the same ADC, H-bridge and UART models on its pins, every cycle) with Yosys's
iCE40 cell models. The same maneuver then runs on the netlist and on the RTL board
(:class:`sim.board_sim.BoardSimulation`, the same plant and seed): the host tool's
:func:`boards.host.run_experiment` over :class:`sim.board_sim.BoardLink` sets a target, starts
the move, waits for the log to fill and reads it back over the UART at :data:`BAUD`, the
fastest baud the board-simulation tests use. The two logs must be equal, every variable of
every entry.
"""

from __future__ import annotations

import hashlib
import inspect
import pathlib
import time

from amaranth.back import verilog

from boards.area import HX8K_LOG_DEPTH
from boards.area_flow import stage_sources, synthesise
from boards.host import Board, run_experiment
from gen.board import BoardConfig
from hdl.board import BoardTop
from hdl.io import log_layout
from sim.board_sim import BoardLink, BoardSimulation
from sim.gls.netlist import (
    _WRITE_VERILOG,
    _cells_by_type,
    _flow_digest,
    cell_library,
    foreign_cells,
    library_modules,
    stage_models,
)
from sim.gls.run import _DEFINES, _verilator_waivers
from sim.plant import PlantConfig
from sim.rtl import keyed_dir, lock

__all__ = ["BAUD", "board_config", "build_board_netlist", "run_board"]

#: UART baud of the log readout: the fastest the board-simulation tests use.
BAUD = 3_125_000
#: The plant's seed (sensor noise) of the maneuver.
PLANT_SEED = 4
#: The maneuver: the target this many counts above the sensor's idle reading.
STEP_COUNTS = 3000
#: Board time before the first status request (the core released from reset).
SETTLE_S = 0.002
TOP = "adrc_board"


def board_config() -> BoardConfig:
    """The board of the closed-loop run: the external ADC, :data:`BAUD`, the HX8K's log."""
    return BoardConfig(sensor="ext_adc", baud=BAUD, log_depth=HX8K_LOG_DEPTH)


def build_board_netlist(cfg, board_cfg, root, log=print) -> dict:
    """Synthesise the board (``cfg``, ``board_cfg``) for the HX8K (cached under ``root`` by
    content); returns ``verilog`` (the netlist), ``sources`` and ``flags`` for
    :func:`sim.rtl.build_board_harness`, ``cells_by_type``, ``foreign`` (cell types that are
    not vendor primitives) and ``seconds``."""
    work = keyed_dir(pathlib.Path(root), "gls_board_hx8k", cfg, board=board_cfg.changes(),
                     flow=_flow_digest(), write=inspect.getsource(build_board_netlist))
    library = cell_library("ice40")
    with lock(work):
        netlist = work / "netlist.v"
        seconds = {}
        if not netlist.exists():
            rtl = work / "rtl" / f"{TOP}.v"
            rtl.parent.mkdir(parents=True, exist_ok=True)
            rtl.write_text(verilog.convert(BoardTop(cfg, board_cfg), name=TOP,
                                           emit_src=False))
            reads = "\n".join(f"read_verilog -sv {p}" for p in stage_sources([rtl], work))
            t0 = time.perf_counter()
            _, seconds["yosys"] = synthesise("ice40", TOP, reads, work, "hx8k",
                                             extra=_WRITE_VERILOG)
            log(f"board netlist {netlist} ({time.perf_counter() - t0:.0f} s)")
        cells = _cells_by_type(work / "ice40.json", TOP)
        staged = stage_models(library, work, two_state=True)
        waivers = _verilator_waivers(work)
    return {"verilog": netlist, "sources": [netlist, *staged, *waivers],
            # the cell models carry a timescale; the netlist and the harness's wrapper
            # take the same
            "flags": [*_DEFINES, f"-I{work}", "--timescale", "1ns/1ps"],
            "cells_by_type": cells,
            "foreign": foreign_cells(cells, library_modules(library)), "seconds": seconds,
            "digest": hashlib.sha256(netlist.read_bytes()).hexdigest()[:16]}


def _maneuver(cfg, board_cfg, build_root, netlist, log):
    """One maneuver and its log readout on the RTL board (``netlist`` None) or the netlist."""
    plant = PlantConfig.for_controller(cfg, model="single", seed=PLANT_SEED)
    kw = {} if netlist is None else {"netlist": netlist["sources"],
                                     "netlist_flags": netlist["flags"]}
    t0 = time.perf_counter()
    sim = BoardSimulation(cfg, board_cfg, plant, build_root, log=log, **kw)
    build_s = time.perf_counter() - t0
    try:
        t1 = time.perf_counter()
        board = Board(BoardLink(sim), baud=board_cfg.baud)
        layout = log_layout(sim.board.design, depth=board_cfg.log_depth)
        board.link.sleep(SETTLE_S)
        target = board.status()["sensor_0"] + STEP_COUNTS
        entries, status = run_experiment(board, layout, [target])
        sim_s = time.perf_counter() - t1
        cycles, pins = sim.hw.cycles, sim.hw.pin_hash
    finally:
        sim.close()
    return {"entries": [{n: e[n] for n in layout.names} for e in entries],
            "names": list(layout.names), "faults": status["faults"],
            "log_count": status["log_count"], "target": target, "cycles": cycles,
            "pin_hash": f"{pins:016x}",
            "build_s": round(build_s, 1), "sim_s": round(sim_s, 1),
            "cycles_per_s": round(cycles / sim_s)}


def run_board(cfg, root, log=print) -> dict:
    """The closed-loop row: the netlist's maneuver and log against the RTL board's.

    Returns the row of the report: cells, the two runs' cycles, times and rates, the number
    of log entries, how many differ (``mismatches``; any differing variable counts), the
    first differing entry, the distinct values of each logged variable (the log is not
    constant) and ``pins_equal``: the hash of every output pin on every cycle
    (:attr:`sim.rtl.VerilatorBoard.pin_hash`) is the RTL board's."""
    if cfg.channels != 1:
        raise ValueError(f"cfg.channels = {cfg.channels} must be 1 for the board's netlist")
    board_cfg = board_config()
    nl = build_board_netlist(cfg, board_cfg, root, log=log)
    log(f"hx8k_board_1ch: {sum(nl['cells_by_type'].values())} cells, "
        f"foreign {nl['foreign'] or 'none'}")
    row = {"netlist": "hx8k_board_1ch", "family": "iCE40 HX8K", "stage": "synthesis",
           "design": "board (1 channel, closed loop)", "log_depth": board_cfg.log_depth,
           "baud": board_cfg.baud, "cells_by_type": nl["cells_by_type"],
           "vendor_primitives_only": not nl["foreign"], "foreign_cells": nl["foreign"],
           "tool_seconds": nl["seconds"]}
    if nl["foreign"]:
        return {**row, "mismatches": None}
    harness_root = pathlib.Path(root) / "board_harness"
    runs = {}
    for name, netlist in (("rtl", None), ("netlist", nl)):
        r = _maneuver(cfg, board_cfg, harness_root, netlist, log)
        log(f"  {name}: {len(r['entries'])} log entries, faults {r['faults']:#x}, "
            f"{r['cycles']:,} cycles in {r['sim_s']} s ({r['cycles_per_s']:,} cycles/s, "
            f"build {r['build_s']} s)")
        runs[name] = r
    got, want = runs["netlist"]["entries"], runs["rtl"]["entries"]
    differ = [k for k, (a, b) in enumerate(zip(got, want)) if a != b]
    mismatches = len(differ) + abs(len(got) - len(want))
    # the log is not a constant: the maneuver moves every logged variable
    distinct = {n: len({e[n] for e in want}) for n in runs["rtl"]["names"]}
    return {**row, "entries": len(got), "rtl_entries": len(want), "mismatches": mismatches,
            "distinct_values_per_variable": distinct,
            "pins_equal": runs["netlist"]["pin_hash"] == runs["rtl"]["pin_hash"],
            "first_mismatch": (None if not differ else
                               {"entry": differ[0], "netlist": got[differ[0]],
                                "rtl": want[differ[0]]}),
            "faults": runs["netlist"]["faults"], "rtl_faults": runs["rtl"]["faults"],
            "runs": {k: {x: v for x, v in r.items() if x not in ("entries", "names")}
                     for k, r in runs.items()}}
