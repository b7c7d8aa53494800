"""``make area``: open-tool area estimate of the core, and Fmax on iCE40 and ECP5.

Emits the core of a design (``--design FILE``, or ``--preset NAME``; default the simulation
preset: its controller at each ``--channels`` count, its ``[core]`` options under every row and
variant; ``[plant]`` is not read), runs :func:`boards.area_flow.estimate_intel` (EP4CE22 counts from
Yosys's max10/cycloneive runs) with the LEs per block (:func:`boards.area_flow.le_breakdown`),
and places and routes it (:data:`FABRICS`: iCE40 HX8K and UP5K with nextpnr-ice40, ECP5 with
nextpnr-ecp5); writes ``build/reports/area.md`` and ``area.json``.

The core measured is :class:`hdl.core.AdrcEngine` (``tick`` in, no timer, the outputs as the
write-back stream); :class:`hdl.core.AdrcCore` (the engine plus today's parallel output
registers) is counted in a row of its own. No package has pads for the core's ports, so place
and route uses :class:`PadWrapper`: the inputs arrive through a serial shift register and the
output bits are captured into a shift register read out on one pin. Nothing of the core can be
optimised away, and the wrapper adds one register per port bit (reported separately, as it is
not part of the core).
"""

import json
import pathlib
import re
import sys
import time

from amaranth.back import verilog
from amaranth.hdl import Cat, Module, Shape, Signal
from amaranth.lib import wiring
from amaranth.lib.wiring import Flow, In, Out

from boards.area_flow import (
    M9K_COUNT_CELL,
    ecp5_fmax,
    estimate_intel,
    ice40_fmax,
    le_breakdown,
)
from gen import cli, design_file
from gen.progress import Progress
from gen.schedule import SLOW_FABRIC_PIPELINE
from hdl.core import AdrcEngine
from hdl.emit import emit

__all__ = ["PadWrapper", "BLOCKS", "blocks_of", "main"]


class PadWrapper(wiring.Component):
    """The core behind a 1-bit serial input and a 1-bit serial output (for pad-limited P&R).

    ``component`` is :class:`hdl.core.AdrcEngine` (default) or :class:`hdl.core.AdrcCore`."""

    sin: In(1)
    sout: Out(1)

    def __init__(self, cfg, component=None, **core_args):
        self._core = (component or AdrcEngine)(cfg, **core_args)
        super().__init__()

    def elaborate(self, platform):
        m = Module()
        m.submodules.core = core = self._core
        ins = [(n, mem) for n, mem in core.signature.members.items() if mem.flow == Flow.In]
        outs = [getattr(core, n) for n, mem in core.signature.members.items()
                if mem.flow == Flow.Out]
        width_in = sum(Shape.cast(mem.shape).width for _, mem in ins)
        sreg_in = Signal(width_in)
        m.d.sync += sreg_in.eq(Cat(self.sin, sreg_in[:-1]))
        pos = 0
        for n, mem in ins:
            w = Shape.cast(mem.shape).width
            m.d.comb += getattr(core, n).eq(sreg_in[pos:pos + w])
            pos += w
        flat = Cat(*outs)
        sreg_out = Signal(len(flat))
        # the engine's outputs are its write-back stream: captured on each of its words
        capture = core.done | core.out_valid if hasattr(core, "out_valid") else core.done
        with m.If(capture):
            m.d.sync += sreg_out.eq(flat)
        with m.Else():
            m.d.sync += sreg_out.eq(sreg_out[1:])
        m.d.comb += self.sout.eq(sreg_out[0])
        return m


#: The goals of the compact core (issue 9), for the table's configuration (simulation preset,
#: 3 channels): the report states each measured figure beside its goal.
GOALS = {"les": 1500, "multipliers_18x18": 2, "m9k_blocks": 6, "latency_cycles": 100,
         "fmax_mhz": 50.0}


#: Variants of the 3-channel core in the report besides the default, each with its work
#: directory's name: fewer block RAMs (one register-file read port, the microcode in LUTs) for
#: more latency; the pipeline for a slow fabric (placed and routed on the UP5K as well).
VARIANTS = {"1 read port, microcode in LUTs": ("1port", {"read_ports": 1, "ucode": "logic"}),
            "slow-fabric pipeline (`gen.schedule.SLOW_FABRIC_PIPELINE`)":
                ("slow_fabric", {"pipeline": SLOW_FABRIC_PIPELINE})}

#: The variant placed and routed on the UP5K beside the default engine, and its run's key in
#: the report's place-and-route results.
UP5K_VARIANT = "slow-fabric pipeline (`gen.schedule.SLOW_FABRIC_PIPELINE`)"
UP5K_VARIANT_RUN = f"up5k_{VARIANTS[UP5K_VARIANT][0]}"


#: The core's blocks, by the register groups of :func:`boards.area_flow.le_breakdown` (a
#: regular expression on the group name each; the first match wins, the rest is "control").
#: Each group is the register and the logic in front of it, so a block is the stage's logic.
BLOCKS = (
    ("output registers (u, ref, z1..z3 per channel)", r"(port )?(u|ref|z[123])_<i>"),
    ("adder stage: A select, S = A + R", r"s|ext_s|a_rf|a_icpt|on|use_init|r_on"),
    ("rounding shift", r"t|t_c|h|shift\d+|x_negate\d*|x_low0(_\d+)?"),
    ("product / add operand X (negate, abs, select)", r"xp|flag\d+"),
    ("clamp and write-back (register-file data, address)",
     r"y|wdata|bid|mem rf|wen\d+|(port )?out_.*"),
    ("data and coefficient ports, fal() and cycloid ROMs", r"dr|data_r|coef_r|const_coef|"
     r"coef_(gamma|inv_tf|slope)|gain_.*|gamma|hi|seg\d+|mult|mem (fal_.*|cycloid_lut)"),
    ("profile state (phase, 1/tf, tf segment of the largest displacement)",
     r"phase|inv_tf|dseg|cand|cand_v|moving"),
    ("sensors and targets (latched per channel)", r"(y|tgt|tgt_latch)_<i>"),
    ("sequencer (pc, microcode, per-stage operation and channel)", r"pc|mem ucode|op\d+|ch\d+|"
     r"v\d+|busy|done|overrun|init|init_done|start_req|starting"),
)


def blocks_of(groups, blocks=BLOCKS, rest="control (the rest)"):
    """Sum :func:`boards.area_flow.le_breakdown` groups into ``blocks`` (default
    :data:`BLOCKS`; (name, regular expression) pairs, the first match wins, the rest goes to
    ``rest``): block -> ``{"registers", "luts", "groups"}``."""
    out = {name: {"registers": 0, "luts": 0.0, "groups": []} for name, _ in blocks}
    out[rest] = {"registers": 0, "luts": 0.0, "groups": []}
    for g, v in sorted(groups.items()):
        name = next((n for n, rx in blocks if re.fullmatch(rx, g)), rest)
        out[name]["registers"] += v["registers"]
        out[name]["luts"] += v["luts"]
        out[name]["groups"].append(g)
    return out


def core_area(cfg, work, include_cycloneive=False, parallel_outputs=False, **core_args):
    """Emit the engine (:class:`hdl.core.AdrcEngine`; with ``parallel_outputs`` the bare
    :class:`hdl.core.AdrcCore`, today's ports) for ``cfg`` under ``work`` and count it
    (:func:`estimate_intel`), with the LUTs and registers per block (:func:`blocks_of`) in
    ``blocks``."""
    if parallel_outputs:
        v, j = emit(cfg, work / "rtl", bare=True, **core_args)
        top, latency = "adrc_core", json.loads(j.read_text())["latency_cycles"]
    else:
        engine = AdrcEngine(cfg, **core_args)
        top, latency = "adrc_engine", engine.latency_cycles
        v = work / "rtl" / f"{top}.v"
        v.parent.mkdir(parents=True, exist_ok=True)
        v.write_text(verilog.convert(engine, name=top, emit_src=False))
    res = estimate_intel([v], top, work / "intel", include_cycloneive=include_cycloneive)
    res["latency_cycles"] = latency
    groups = le_breakdown(res["runs"]["max10"]["netlist"], top)
    res["blocks"] = blocks_of(groups)
    res["register_groups"] = groups
    res["m9k_by_memory"] = m9k_by_memory(res["runs"]["max10"]["netlist"], top)
    return res


def m9k_by_memory(netlist_path, top):
    """M9K blocks per memory of the design (by the memory's name in the counting netlist)."""
    modules = json.loads(pathlib.Path(netlist_path).read_text())["modules"]
    cells = next(m for n, m in modules.items() if n.lstrip("\\") == top)["cells"]
    out = {}
    for name, cell in cells.items():
        if cell["type"] == M9K_COUNT_CELL:
            out[name.split(".")[0]] = out.get(name.split(".")[0], 0) + 1
    return dict(sorted(out.items()))


#: The place-and-route runs of the report: (name, flow, device).
FABRICS = (("hx8k", ice40_fmax, "hx8k"), ("up5k", ice40_fmax, "up5k"),
           ("ecp5_25k", ecp5_fmax, "25k"))


def core_pnr(cfg, work, fabric, tag=None, **core_args):
    """Place and route the engine behind :class:`PadWrapper` at 50 MHz on ``fabric`` (a name
    of :data:`FABRICS`); ``tag`` names the run's files (default: the fabric)."""
    _, flow, device = next(f for f in FABRICS if f[0] == fabric)
    tag = tag or fabric
    pv = work / f"adrc_core_pads_{tag}.v"
    work.mkdir(parents=True, exist_ok=True)
    pv.write_text(verilog.convert(PadWrapper(cfg, **core_args), name="adrc_core_pads",
                                  emit_src=False))
    res = flow([pv], "adrc_core_pads", work / tag, device=device,
               clock_mhz=GOALS["fmax_mhz"])
    res["note"] = ("engine behind a serial pad wrapper (one register per port bit added); "
                   f"{res['device']}, nextpnr --freq 50, seed {res['seed']}")
    return res


def _goal(value, goal, at_most=True):
    ok = value <= goal if at_most else value >= goal
    return f"{'met' if ok else 'missed'} ({'<=' if at_most else '>='} {goal:,})"


def write_core_report(rows, pnr, out_dir, preset_name, command, variants=None,
                      provenance=None):
    """``area.md`` and ``area.json``: the core for each channel count and its place and route
    runs (``provenance``, :func:`gen.cli.provenance`, into ``area.json`` when given;
    ``preset_name``: a preset's name, or what the design is)."""
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    what = (f"{preset_name} preset" if preset_name in design_file.DESIGN_PRESETS
            else preset_name)
    lines = [f"# Area and timing of the core (`hdl.core.AdrcEngine`, {what})",
             "",
             f"Produced by `{command}`. LEs, registers, multipliers and M9K from Yosys "
             "`synth_intel -family max10` (the EP4CE22's LE, multiplier and M9K architecture; "
             "see the caveats in `area.json` for the direction of each error). The core "
             "counted is `hdl.core.AdrcEngine`: tick in, no timer, the outputs as its "
             "write-back stream (`out_valid`, `out_key`, `out_channel`, `out_data`); "
             "`hdl.core.AdrcCore` is the engine plus one register per output and channel "
             "(today's parallel ports u/ref/z1..z3 per channel), counted in its own row.", "",
             "| channels | LEs | registers | LUT cells | 18x18 mult | 9x9 mult | M9K | "
             "latency (cycles) |", "|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for n, r in sorted(rows.items()):
        d = r["les_detail"]
        lines.append(f"| {n} | {r['les']['used']:,} | {d['registers']:,} | "
                     f"{d['lut_cells']:,} | {r['mult_18x18']['used']} | {r['mult_9x9']['used']} "
                     f"| {r['m9k_blocks']['used']} | {r['latency_cycles']} |")
    for name, r in (variants or {}).items():
        d = r["les_detail"]
        lines.append(f"| 3, {name} | {r['les']['used']:,} | {d['registers']:,} | "
                     f"{d['lut_cells']:,} | {r['mult_18x18']['used']} | {r['mult_9x9']['used']} "
                     f"| {r['m9k_blocks']['used']} | {r['latency_cycles']} |")
    if 3 in rows:
        r = rows[3]
        lines += ["", "Goals (3 channels):", "",
                  f"- LEs {r['les']['used']:,}: {_goal(r['les']['used'], GOALS['les'])}",
                  f"- 18x18 multipliers {r['mult_18x18']['used']}: "
                  f"{_goal(r['mult_18x18']['used'], GOALS['multipliers_18x18'])}",
                  f"- M9K {r['m9k_blocks']['used']}: "
                  f"{_goal(r['m9k_blocks']['used'], GOALS['m9k_blocks'])}",
                  f"- latency {r['latency_cycles']} cycles: "
                  f"{_goal(r['latency_cycles'], GOALS['latency_cycles'])}"]
        if r.get("m9k_by_memory"):
            lines += ["", "M9K by memory (3 channels): " + ", ".join(
                f"`{k}` {v}" for k, v in r["m9k_by_memory"].items()) + "; the memories "
                "(width x depth, before mapping): " + ", ".join(
                f"{x['width_bits']} x {x['depth_words']}" for x in r["memories"]
                if x["depth_words"] * x["width_bits"] > 256) + ". Yosys's M9K rules know one "
                "read and one write port: a memory with two read ports is one copy per port."]
    if 3 in rows and "blocks" in rows[3]:
        r = rows[3]
        lines += ["", "## Where the LEs go (3 channels)", "",
                  "Each register of the max10 netlist is counted in its block, each LUT in the "
                  "blocks whose input cone holds it (the logic between registers, RAMs and the "
                  "multiplier, traced back from the block's registers; a shared LUT split "
                  "equally): `boards.area_flow.le_breakdown`, blocks in "
                  "`boards.area_core.BLOCKS`. An LE holds one LUT and one register, so a "
                  "block's LEs lie between max(LUTs, registers) and their sum "
                  f"({r['les_detail']['registers_paired_with_their_lut']:,} registers of the "
                  "core share an LE with their LUT).", "",
                  "| block | registers | LUTs | register groups |", "|---|---:|---:|---|"]
        for name, b in sorted(r["blocks"].items(), key=lambda kv: -(kv[1]["luts"]
                                                                   + kv[1]["registers"])):
            groups = ", ".join(f"`{g}`" for g in b["groups"][:12])
            more = f" and {len(b['groups']) - 12} more" if len(b["groups"]) > 12 else ""
            lines.append(f"| {name} | {b['registers']:,} | {b['luts']:,.0f} | "
                         f"{groups}{more} |")
        tot_r = sum(b["registers"] for b in r["blocks"].values())
        tot_l = sum(b["luts"] for b in r["blocks"].values())
        lines.append(f"| total | {tot_r:,} | {tot_l:,.0f} | |")
    if pnr:
        lines += ["", "## Place and route, engine, 3 channels, nextpnr `--freq 50`", "",
                  "iCE40: logic cells (one LUT4, one flip-flop, one carry each); ECP5: LUT4s "
                  "(`TRELLIS_COMB`). DSP: iCE40 `SB_MAC16` / ECP5 `MULT18X18D`; BRAM: "
                  "`SB_RAM40_4K` / `DP16KD`. The HX8K has no DSP: its multiplier is soft. "
                  "nextpnr places the ECP5 LFE5U-12F on the 25F's die, so the 25F is given.", "",
                  "| device | logic cells | DSP | BRAM | Fmax (MHz) | 50 MHz | critical path "
                  "(from -> to, delay: logic + routing) |", "|---|---:|---:|---:|---:|---|---|"]
        for f in pnr.values():
            cp = f["critical_path"]
            path = (f"{cp['from']} -> {cp['to']}, {cp['delay_ns']} ns: {cp['logic_ns']} + "
                    f"{cp['routing_ns']}" if cp else "-")
            lc = f["logic_cells"]
            lines.append(f"| {f['device']} | {lc['used']:,} / {lc['total']:,} "
                         f"({lc['percent']:.1f} %) | {f['dsp']['used']} / {f['dsp']['total']} | "
                         f"{f['bram']['used']} / {f['bram']['total']} | {f['fmax_mhz']} | "
                         f"{'met' if f['met'] else 'not met'} | {path} |")
        slow = (variants or {}).get(UP5K_VARIANT)
        if slow and UP5K_VARIANT_RUN in pnr and "up5k" in pnr and 3 in rows:
            f0, f1 = pnr["up5k"], pnr[UP5K_VARIANT_RUN]
            lines += ["", f"The UP5K goal (50 MHz with the 3-channel configuration): the default "
                      f"pipeline {f0['fmax_mhz']} MHz, {'met' if f0['met'] else 'missed'}; "
                      f"the {UP5K_VARIANT} {f1['fmax_mhz']} MHz, "
                      f"{'met' if f1['met'] else 'missed'}, with LEs {slow['les']['used']:,} "
                      f"{_goal(slow['les']['used'], GOALS['les'])} and latency "
                      f"{slow['latency_cycles']} cycles "
                      f"{_goal(slow['latency_cycles'], GOALS['latency_cycles'])}."]
        lines += ["", "The pad wrapper adds one register per port bit (inputs shifted in "
                  "serially, outputs captured on each write-back word and on done): the logic "
                  "cells include them."]
    md, js = out_dir / "area.md", out_dir / "area.json"
    md.write_text("\n".join(lines) + "\n")
    js.write_text(json.dumps({"preset": preset_name, "command": command, "goals": GOALS,
                              **({"provenance": provenance} if provenance else {}),
                              "intel": {str(n): r for n, r in rows.items()},
                              "variants": variants or {}, "pnr": pnr},
                             indent=2, sort_keys=True) + "\n")
    return md, js


def build_parser():
    ap = cli.Parser(prog="python -m boards.area_core", description=__doc__.splitlines()[0])
    design_file.add_design_arguments(ap, default_preset="simulation")
    ap.add_argument("--out", default="build/reports", type=cli.output_dir())
    ap.add_argument("--channels", default="1,3,5", type=cli.list_of(
        cli.int_range(1, 8, note="gen.config"), max_items=8),
                    help="comma-separated channel counts to count")
    ap.add_argument("--no-ice40", "--no-pnr", action="store_true",
                    help="skip the place and route runs (iCE40, ECP5)")
    ap.add_argument("--cycloneive", action="store_true",
                    help="also run the slow all-soft-multiplier cycloneive count")
    return ap


def main(argv=None):
    return cli.run(build_parser(), _main, argv, with_provenance=True)


def _main(args, prov):
    design = design_file.resolve_design(args)
    prov = {**prov, "design": design.describe()}
    base_args = design.core.core_args()

    def controller(channels):
        # the design's controller at a channel count of the sweep
        return design.controller.replace(channels=channels)

    def core_args(**variant):
        return {**base_args, **variant}

    work = pathlib.Path("build/area")
    rows = {}
    steps = len(args.channels) + 1 + len(VARIANTS) + (0 if args.no_ice40 else len(FABRICS) + 1)
    with Progress("area", steps, unit="step", heartbeat=True, interval_s=15.0) as bar:
        for n in args.channels:
            t0 = time.time()
            rows[n] = core_area(controller(channels=n), work / f"core_{n}ch",
                                include_cycloneive=args.cycloneive, **core_args())
            bar.write(f"{n} channels: {rows[n]['les']['used']} LE ({time.time() - t0:.0f} s)")
            bar.update()
        variants = {"with parallel output registers (`AdrcCore`)": core_area(
            controller(channels=3), work / "core_3ch_parallel", parallel_outputs=True,
            **core_args())}
        bar.update()
        for name, (slug, variant_args) in VARIANTS.items():
            variants[name] = core_area(controller(channels=3),
                                       work / f"core_3ch_{slug}", **core_args(**variant_args))
            bar.write(f"3 channels, {name}: {variants[name]['les']['used']} LE")
            bar.update()
        pnr = {}
        if not args.no_ice40:
            for fabric, _, _ in FABRICS:
                t0 = time.time()
                pnr[fabric] = core_pnr(controller(channels=3), work / "pnr", fabric,
                                       **core_args())
                bar.write(f"{fabric}: {pnr[fabric]['fmax_mhz']} MHz ({time.time() - t0:.0f} s)")
                bar.update()
            r = core_pnr(controller(channels=3), work / "pnr", "up5k",
                         tag=UP5K_VARIANT_RUN, **core_args(**VARIANTS[UP5K_VARIANT][1]))
            r["device"] += (f", {UP5K_VARIANT}, latency "
                            f"{variants[UP5K_VARIANT]['latency_cycles']}")
            pnr[UP5K_VARIANT_RUN] = r
            bar.write(f"up5k, {UP5K_VARIANT}: {r['fmax_mhz']} MHz")
            bar.update()
    command = prov["command"]
    label = design.source.removeprefix("preset ")
    if not design.source.startswith("preset "):
        label = f"design {label}, hash {design.hash}"
    md, js = write_core_report(rows, pnr, args.out, label, command.strip(), variants,
                               provenance=prov)
    print(f"wrote {md} and {js}")
    print(md.read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
