"""``make gls``: every netlist of :data:`sim.gls.netlist.TARGETS` against the integer model,
the mutants of :data:`sim.gls.mutants.MUTANTS`, and the report (``build/reports/gls.md`` and
``gls.json``).

Per netlist: the vendor-primitives check (no generic ``$`` cell, and no vendor cell
without a model, left), then the three equality stimuli (random, corner, loop) on Verilator,
``--ticks`` in all (10^5 by default, a third each; ``--routed-ticks`` sets the routed
netlist's apart);
one netlist (:data:`ICARUS_NETLIST`) once more on Icarus
(``--icarus-ticks``; Icarus is far slower on a gate-level netlist); each mutant on Icarus
(:data:`MUTANT_SIMULATOR` names the exceptions; ``--mutant-ticks``), which must show
mismatches, on every netlist that equals the model.
The board's netlist (:mod:`sim.gls.board`, :data:`BOARD_NETLIST`) runs one maneuver and its
log readout in the closed loop, on the board simulation's pin models, against the RTL board.
The DE0-Nano's row needs Quartus (its own simulation netlist and Intel's cell library), and is
skipped with the reason when ``quartus_sh`` is not on PATH.
"""

from __future__ import annotations

import json
import pathlib
import shutil
import sys
import time

from gen import cli
from gen.config import preset
from sim.gls.board import run_board
from sim.gls.mutants import MUTANTS, write_mutant
from sim.gls.netlist import QUARTUS_TARGET, TARGETS, build_netlist
from sim.gls.run import simulate

__all__ = ["MODES", "run_target", "run_mutants", "write_report", "main"]

#: The netlist run on Icarus as well (the cross-check of the Verilator runs).
ICARUS_NETLIST = "hx8k_synth_1ch"

#: The mutants' simulator where it is not Icarus: the routed netlist's serial pad adapter
#: makes Icarus too slow for the ticks its ROM-word mutant needs (docs/gls.md), and Icarus 11
#: cannot compile Yosys's ECP5 models (a ``$error`` in a generate branch).
MUTANT_SIMULATOR = {"hx8k_routed": "verilator", "ecp5_synth": "verilator",
                    "ecp5_lutram_synth": "verilator"}

#: The closed-loop row's name (:func:`sim.gls.board.run_board`), beside the core's netlists.
BOARD_NETLIST = "hx8k_board_1ch"

#: The equality stimuli and their seeds (apart from the RTL equality runs' seeds).
MODES = (("random", 501), ("corner", 502), ("loop", 503))


def run_target(target, preset_name, root, ticks, *, sims=("verilator",), icarus_ticks=0,
               log=print):
    """Build ``target``'s netlist and run every stimulus of :data:`MODES`; returns the row of
    the report."""
    cfg = preset(preset_name, channels=target.channels)
    t0 = time.perf_counter()
    nl = build_netlist(target, cfg, root)
    log(f"{target.name}: netlist {nl.verilog} ({time.perf_counter() - t0:.0f} s), "
        f"{sum(nl.cells_by_type.values())} cells, foreign {nl.foreign or 'none'}")
    runs = []
    if nl.foreign:
        log(f"{target.name}: cells without a model left ({nl.foreign}), not simulated")
    else:
        for sim in sims:
            # ticks (and icarus_ticks) are per netlist, shared out over the stimuli
            total = icarus_ticks if sim == "icarus" else ticks
            n = -(-total // len(MODES))
            for mode, seed in MODES if n > 0 else ():
                r = simulate(nl, cfg, mode, seed, n, sim, capacity=n)
                log(f"  {sim} {mode}: {r['ticks']} ticks, {r['mismatches']} mismatches, "
                    f"{r['cycles_per_s']:,} cycles/s (build {r['build_s']:.0f} s)")
                runs.append(r)
    return {"netlist": target.name, "family": target.family, "stage": target.stage,
            "pipeline": target.pipeline_name, "channels": target.channels,
            "verilog": str(nl.verilog), "cells_by_type": nl.cells_by_type,
            "vendor_primitives_only": not nl.foreign, "foreign_cells": nl.foreign,
            "tool_seconds": nl.seconds, "timing": nl.timing, "runs": runs,
            "our_models": nl.our_models,
            "ticks": sum(r["ticks"] for r in runs),
            "mismatches": sum(r["mismatches"] for r in runs)}


def run_mutants(target, preset_name, root, ticks, mutants=None, *, sim="icarus", log=print):
    """Each mutant of ``target`` (default :data:`MUTANTS`) on ``sim`` for ``ticks`` ticks of
    its stimulus, after a control run of the unmutated netlist (which must equal
    the model, or no mutant is run). Returns (one entry per mutant, ``caught``: it showed a
    mismatch; the reason they were not run, or None)."""
    cfg = preset(preset_name, channels=target.channels)
    nl = build_netlist(target, cfg, root)
    mutants = MUTANTS.get(target.name, ()) if mutants is None else mutants
    # the control runs: the unmutated netlist on the same simulator and stimuli
    for stimulus in sorted({m.stimulus for m in mutants}):
        control = simulate(nl, cfg, stimulus, 601, ticks, sim)
        log(f"  control (no mutant, {stimulus}): {control['mismatches']} of "
            f"{control['ticks']} ticks differ")
        if control["mismatches"]:
            return [], {"netlist": target.name, "reason": (
                f"the unmutated netlist already shows {control['mismatches']} mismatching "
                f"ticks of {control['ticks']} ({stimulus}) on {sim}: its mutants would show "
                f"nothing")}
    if not mutants:
        return [], {"netlist": target.name, "reason": "no mutants defined"}
    out = []
    for m in mutants:
        path, what = write_mutant(nl.verilog, m, nl.verilog.parent)
        r = simulate(nl, cfg, m.stimulus, 601, ticks, sim, verilog=path, tag=f"_{m.name}")
        log(f"  mutant {m.name}: {what}: {r['mismatches']} of {r['ticks']} ticks differ")
        out.append({"netlist": target.name, "family": target.family, "mutant": m.name,
                    "kind": m.kind, "change": what, "stimulus": m.stimulus,
                    "ticks": r["ticks"],
                    "mismatches": r["mismatches"], "caught": r["mismatches"] > 0,
                    "first_mismatch_tick": (r["first_mismatches"][0][0]
                                            if r["first_mismatches"] else None),
                    "simulator": sim})
    return out, None


def quartus_row():
    """The DE0-Nano row: run when Quartus is installed, else skipped with the reason."""
    found = shutil.which("quartus_sh")
    reason = ("needs Quartus: quartus_sh is not on PATH (Quartus writes the simulation "
              "netlist with its EDA netlist writer, simulated with Intel's cell library)")
    return {"netlist": QUARTUS_TARGET.name, "family": QUARTUS_TARGET.family,
            "stage": QUARTUS_TARGET.stage, "skipped": reason if not found else
            f"quartus_sh found at {found}, but this flow has no Quartus run yet"}


def _cells(cells_by_type):
    return ", ".join(f"{k} {v:,}" for k, v in cells_by_type.items() if k != "$scopeinfo")


def _board_lines(board):
    """The closed-loop section of the report."""
    lines = ["", "## The board's netlist in the closed loop", "",
             f"`{board['netlist']}`: {board['design']}, log depth {board['log_depth']}, "
             f"UART at {board['baud']:,.0f} Bd; {_cells(board['cells_by_type'])}"
             + ("" if board["vendor_primitives_only"] else
                f"; CELLS WITHOUT A MODEL: {board['foreign_cells']}"), ""]
    if board.get("mismatches") is None:
        return lines + ["Not simulated (cells without a model left)."]
    lines += ["| board | log entries | entries differing from the RTL board's | faults | "
              "cycles | wall s | cycles/s | build s |", "|---|---:|---:|---|---:|---:|---:|---:|"]
    for name, r in board["runs"].items():
        n = board["entries"] if name == "netlist" else board["rtl_entries"]
        lines.append(f"| {name} | {n} | {board['mismatches'] if name == 'netlist' else '-'} | "
                     f"{r['faults']:#x} | {r['cycles']:,} | {r['sim_s']} | "
                     f"{r['cycles_per_s']:,} | {r['build_s']} |")
    lines += ["", "Every output pin on every cycle (the harness's pin hash) "
              + ("equals" if board["pins_equal"] else "DIFFERS FROM") + " the RTL board's; "
              "distinct values per logged variable (the log is not constant): "
              + ", ".join(f"{k} {v}" for k, v in board["distinct_values_per_variable"].items())
              + "."]
    if board["first_mismatch"]:
        lines += ["", f"First differing entry: {board['first_mismatch']}"]
    return lines


def write_report(rows, mutants, skipped, out_dir, command, skipped_mutants=(), board=None):
    """``gls.md`` and ``gls.json`` under ``out_dir`` (``board``: the closed-loop row of
    :func:`sim.gls.board.run_board`)."""
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    lines = ["# Gate-level simulation: the netlists against the integer model", "",
             f"Produced by `{command}`. Each netlist is the bare core (`hdl.core.AdrcCore`) "
             "synthesised with the area flow's Yosys script (`boards.area_flow.synth_script`; "
             "routed: nextpnr's `--write` JSON written back by Yosys), simulated with Yosys's "
             "cell models (functional, zero delay) against `gen.model.IntModel`, every output "
             "of every tick (a tick with any output different is a mismatch).", "",
             "| netlist | family | stage | pipeline | ch | modelled vendor cells only | "
             "simulator | stimulus | ticks | mismatches | cycles/s |",
             "|---|---|---|---|---:|---|---|---|---:|---:|---:|"]
    for row in rows:
        for r in row["runs"] or [{"simulator": "-", "mode": "-", "ticks": 0,
                                  "mismatches": "-", "cycles_per_s": 0}]:
            lines.append(f"| {row['netlist']} | {row['family']} | {row['stage']} | "
                         f"{row['pipeline']} | {row['channels']} | "
                         f"{'yes' if row['vendor_primitives_only'] else 'NO'} | "
                         f"{r['simulator']} | {r['mode']} | {r['ticks']:,} | "
                         f"{r['mismatches']} | {r['cycles_per_s']:,} |")
    for s in skipped:
        lines.append(f"| {s['netlist']} | {s['family']} | {s['stage']} | - | - | - | - | - | "
                     f"- | - | skipped: {s['skipped']} |")
    lines += ["", "## Cells by type", ""]
    for row in rows:
        t = row.get("timing")
        extra = (f"; nextpnr Fmax {t['fmax_mhz']} MHz at a {t['clock_mhz']:g} MHz target "
                 f"({'met' if t['met'] else 'not met'})" if t else "")
        foreign = ("" if row["vendor_primitives_only"] else
                   f"; CELLS WITHOUT A MODEL (generic cells, or vendor cells Yosys ships only "
                   f"as blackboxes), NOT SIMULATED: {row['foreign_cells']}")
        ours = (f"; simulated with OUR model of {', '.join(row['our_models'])} "
                "(`sim/gls/models/`), not a vendor one" if row.get("our_models") else "")
        lines.append(f"- `{row['netlist']}`: {_cells(row['cells_by_type'])}{foreign}{ours}"
                     f"{extra}")
    if mutants:
        lines += ["", "## Mutants (each must show a mismatch)", "",
                  "| netlist | mutant | change | simulator | stimulus | ticks | mismatching ticks "
                  "| first | caught |", "|---|---|---|---|---|---:|---:|---:|---|"]
        lines += [f"| {m['netlist']} | {m['mutant']} | {m['change']} | {m['simulator']} | "
                  f"{m['stimulus']} | "
                  f"{m['ticks']} | {m['mismatches']} | {m['first_mismatch_tick']} | "
                  f"{'yes' if m['caught'] else 'NO'} |" for m in mutants]
    lines += [f"- mutants of `{m['netlist']}` not run: {m['reason']}" for m in skipped_mutants]
    if board is not None:
        lines += _board_lines(board)
    md, js = out_dir / "gls.md", out_dir / "gls.json"
    md.write_text("\n".join(lines) + "\n")
    js.write_text(json.dumps({"command": command, "netlists": rows, "mutants": mutants,
                              "skipped": skipped, "mutants_not_run": list(skipped_mutants),
                              "board": board},
                             indent=1, sort_keys=True) + "\n")
    return md, js


def build_parser():
    names = [t.name for t in TARGETS] + [BOARD_NETLIST]
    bound = "a bound against a typo starting a days-long run"
    ap = cli.Parser(prog="python -m sim.gls", description=__doc__.splitlines()[0])
    cli.add_preset(ap, "simulation")
    ap.add_argument("--out", type=cli.output_dir(), default="build/reports")
    ap.add_argument("--root", type=cli.output_dir(), default="build/gls")
    ap.add_argument("--ticks", type=cli.int_range(0, 10**7, note=bound), default=100_000,
                    help="Verilator ticks per netlist, shared out over the three stimuli")
    ap.add_argument("--routed-ticks", type=cli.int_range(0, 10**7, note=bound), default=None,
                    help="Verilator ticks of the routed netlist (its serial pad adapter makes "
                         "it slower than the others), over the three stimuli (default: --ticks)")
    ap.add_argument("--icarus-ticks", type=cli.int_range(0, 10**6, note=bound), default=900,
                    help="Icarus ticks of ICARUS_NETLIST, over the three stimuli")
    ap.add_argument("--mutant-ticks", type=cli.int_range(0, 10**5, note=bound), default=60,
                    help="ticks per mutant (on Icarus, or MUTANT_SIMULATOR's)")
    ap.add_argument("--icarus-only", action="store_true",
                    help="every netlist on Icarus only (--icarus-ticks each), no Verilator "
                         "build (minutes per netlist)")
    ap.add_argument("--only", default=None, type=cli.list_of(cli.choice(*names),
                                                             max_items=len(names)),
                    help="comma-separated netlist names (default: all of them)")
    return ap


def main(argv=None):
    return cli.run(build_parser(), lambda args: _main(args, argv), argv)


def _main(args, argv):
    names = [t.name for t in TARGETS] + [BOARD_NETLIST]
    only = names if args.only is None else list(args.only)
    board = None
    rows, mutants, skipped_mutants = [], [], []
    targets = [t for t in TARGETS if t.name in only]
    command = ("python -m sim.gls " + " ".join(argv if argv is not None
                                               else sys.argv[1:])).strip()
    for target in targets:
        if args.icarus_only:
            sims = ("icarus",)
        else:
            sims = (("verilator", "icarus") if target.name == ICARUS_NETLIST
                    and args.icarus_ticks else ("verilator",))
        routed = target.stage == "routed" and args.routed_ticks is not None
        ticks = args.routed_ticks if routed else args.ticks
        rows.append(run_target(target, args.preset, args.root, ticks, sims=sims,
                               icarus_ticks=args.icarus_ticks))
        if args.mutant_ticks and rows[-1]["vendor_primitives_only"]:
            caught, skipped = run_mutants(target, args.preset, args.root, args.mutant_ticks,
                                          sim=MUTANT_SIMULATOR.get(target.name, "icarus"))
            mutants += caught
            skipped_mutants += [skipped] if skipped else []
        # after each netlist, so that an interrupted run leaves what it measured
        md, js = write_report(rows, mutants, [quartus_row()], args.out, command,
                              skipped_mutants)
    if BOARD_NETLIST in only:
        board = run_board(preset(args.preset, channels=1), args.root)
    md, js = write_report(rows, mutants, [quartus_row()], args.out, command, skipped_mutants,
                          board)
    print(f"wrote {md} and {js}")
    print(md.read_text())
    bad = [r["netlist"] for r in rows + ([board] if board else [])
           if r["mismatches"] or not r["vendor_primitives_only"]
           or not r.get("pins_equal", True)]
    missed = [f"{m['netlist']}/{m['mutant']}" for m in mutants if not m["caught"]]
    if bad or missed:
        print(f"FAILED: netlists {bad}, mutants not caught {missed}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
