"""Board-level area: the whole DE0-Nano design beside the EP4CE22's totals.

``python -m boards.area [--preset experiment] [--channels 1] [--no-ice40]`` emits
:class:`hdl.board.BoardTop` (core, ADC interface, PWM, UART link, dispatcher, logger,
watchdog), counts it with :func:`boards.area_flow.estimate_intel` and writes
``build/de0_nano/resources.json`` and ``resources.md``.

What the estimate over- and under-counts, besides the caveats of :mod:`boards.area_flow`:

* the Intel I/O buffers of the platform top are not in :class:`BoardTop` (they are in the I/O
  elements, not LEs, on the real device), so nothing is missed there; the reset synchroniser
  the platform adds (2 registers) is;
* the logger RAM is counted by Yosys's M9K rules; Quartus may pack it differently (the
  analytic minimum from the M9K modes is given beside it, :func:`hdl.io.logger.m9k_blocks`);
* LUT counts come without carry chains (pessimistic for the counters and comparators of the
  I/O blocks as for the core).

With ``--ice40`` (default on) the same design is placed and routed on an iCE40 HX8K for an Fmax
figure, with the log shortened to 511 entries because the core's 15 RAM40_4K blocks and a longer
record do not fit the HX8K's 32 (that is the only change).
"""

import json
import pathlib
import re
import time

from amaranth.back import verilog

from boards.area_core import blocks_of
from boards.area_flow import EP4CE22, estimate_intel, ice40_fmax, le_breakdown
from boards.build import add_board_arguments, board_design
from gen import cli
from gen.board import BoardConfig
from gen.progress import Progress
from hdl.board import BoardTop

__all__ = ["main", "board_resources", "BOARD_BLOCKS", "memories_in_logic", "HX8K_LOG_DEPTH"]

#: Log depth (entries) of the board placed on the iCE40 HX8K: the core's 15 RAM40_4K blocks and
#: a 1023-entry log (18) exceed the HX8K's 32.
HX8K_LOG_DEPTH = 511

#: The board's blocks, by the register groups of :func:`boards.area_flow.le_breakdown` (a
#: regular expression on the group name each, the first match wins; the rest is the board
#: top). A group is a register and the logic in front of it, so the logic that selects a
#: response byte shows where that byte goes (the framer's CRC and the UART transmitter).
BOARD_BLOCKS = (
    ("core: datapath and sequencer (`AdrcEngine`)", r"core\.engine\..*|mem core"),
    ("core: output registers the board reads (u; synthesis drops the rest)",
     r"core\.\w+_<i>"),
    ("multiplier inputs (core, u -> PWM code, PWM on-time)", r"mult"),
    ("link: frame parser (CRC check, 7 counters, request buffer)", r"parser\..*"),
    ("link: dispatcher (status snapshot, log readout, targets)", r"dispatch\..*"),
    ("link: response framer (CRC, byte select)", r"framer\..*"),
    ("link: UART transmitter and receiver", r"uart_(tx|rx).*"),
    ("PWM (u -> code -> on-time, dead band)", r"pwm\..*|(port )?pwm_.*"),
    ("logger (z2, z3 requantised from the write-back, write address; RAM in M9K)",
     r"logger\..*|mem logger|log_.*"),
    ("sensor ADC interface", r"adc\..*|(port )?adc_.*"),
    ("watchdog (and the bit per channel of z3 beyond its limit)",
     r"watchdog\..*|z3_over_limit_<i>"),
)
BOARD_REST = "board top (period phase, release, PWM alignment, LEDs)"


def memories_in_logic(path):
    """The memories of a ``mem_in_logic.json`` dump (:func:`boards.area_flow.estimate_intel`'s
    max10 run) by the module that holds them: module -> ``{"count", "bits", "tables"}``
    (``tables``: how many are Yosys ``proc_rom`` tables, i.e. constants looked up by a signal,
    read without a clock)."""
    modules = json.loads(pathlib.Path(path).read_text())["modules"]
    out = {}
    for mod in modules.values():
        for name, cell in mod.get("cells", {}).items():
            if cell["type"] != "$mem_v2":
                continue
            # "$flatten\\core.\\engine.$auto$proc_rom..." -> "core.engine"
            path_parts = re.findall(r"\\([A-Za-z_][\w]*)\.", name)
            owner = ".".join(path_parts) or "(top)"
            p_ = cell["parameters"]
            width, depth = (int(p_[k], 2) if isinstance(p_[k], str) else p_[k]
                            for k in ("WIDTH", "SIZE"))
            entry = out.setdefault(owner, {"count": 0, "bits": 0, "tables": 0})
            entry["count"] += 1
            entry["bits"] += width * depth
            entry["tables"] += "proc_rom" in name
    return out


def _emit(cfg, path, board_config=None, core=None):
    board = BoardTop(cfg, board_config, core)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(verilog.convert(board, name="adrc_board", emit_src=False))
    return board


def board_resources(cfg, work_dir, board_config=None, core=None, *, include_cycloneive=False,
                    ice40=True):
    """Estimate the board design; returns the result dict written to resources.json."""
    work_dir = pathlib.Path(work_dir)
    v = work_dir / "rtl" / "adrc_board.v"
    board_config = BoardConfig() if board_config is None else board_config
    board = _emit(cfg, v, board_config, core)
    t0 = time.time()
    res = estimate_intel([v], "adrc_board", work_dir / "intel",
                         include_cycloneive=include_cycloneive)
    res["estimate_seconds"] = round(time.time() - t0, 1)
    groups = le_breakdown(res["runs"]["max10"]["netlist"], "adrc_board")
    res["blocks"] = {name: {k: v[k] for k in ("registers", "luts")}
                     for name, v in blocks_of(groups, BOARD_BLOCKS, BOARD_REST).items()}
    res["memories_in_logic"] = memories_in_logic(work_dir / "intel" / "max10"
                                                 / "mem_in_logic.json")
    lay = board.layout
    res["logger"] = {**lay.describe(), "m9k_blocks_analytic": lay.m9k_blocks,
                     "m9k_bits_per_block": EP4CE22["m9k_bits_per_block"]}
    res["design"] = {"preset": cfg.name, "channels": cfg.channels, "top": "adrc_board",
                     "board": board.describe()}
    if ice40:
        v2 = work_dir / "rtl_ice40" / "adrc_board.v"
        _emit(cfg, v2, board_config.replace(log_depth=HX8K_LOG_DEPTH), core)
        t0 = time.time()
        res["ice40"] = ice40_fmax([v2], "adrc_board", work_dir / "ice40", device="hx8k",
                                  clock_mhz=50.0)
        res["ice40"]["note"] = (f"log_depth {HX8K_LOG_DEPTH}: the core's 15 RAM40_4K blocks "
                                "and a 1023-entry log (18) exceed the HX8K's 32")
        res["ice40_seconds"] = round(time.time() - t0, 1)
    return res


def _row(label, r):
    pct = "-" if r["percent"] is None else f"{r['percent']:.2f} %"
    return f"| {label} | {r['used']:,} | {r['total']:,} | {pct} |"


def write_report(res, out_dir, provenance=None):
    """``resources.md`` and ``resources.json`` (with ``provenance``,
    :func:`gen.cli.provenance`, when given); returns their paths."""
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    lg = res["logger"]
    lines = [f"# Board design resources on {res['device']}", "",
             f"`adrc_board`, preset {res['design']['preset']}, {res['design']['channels']} "
             f"channel(s). Open-tool estimate (Yosys `synth_intel -family max10`), not a Quartus "
             f"fit.", "",
             "| resource | used | EP4CE22 total | use |", "|---|---:|---:|---:|",
             _row("logic elements (LEs)", res["les"]),
             _row("18x18 multipliers", res["mult_18x18"]),
             _row("9x9 multipliers", res["mult_9x9"]),
             _row("embedded multiplier blocks", res["multiplier_blocks"]),
             _row("memory bits", res["memory_bits"]),
             _row("M9K blocks", res["m9k_blocks"]), "",
             f"Logger: {lg['depth']} entries x {lg['width_bits']} bits = {lg['memory_bits']:,} "
             f"bits; fewest M9K by the block's modes: {lg['m9k_blocks_analytic']} "
             f"({lg['m9k_blocks_analytic'] * lg['m9k_bits_per_block']:,} bits of capacity).", ""]
    if "blocks" in res:
        d = res["les_detail"]
        unpaired = d["registers"] - d["registers_paired_with_their_lut"]
        lines += ["## Where the logic goes", "",
                  f"LUTs and registers by block (`boards.area_flow.le_breakdown`: a LUT shared "
                  f"by the logic of several register groups is split among them). LEs = "
                  f"{d['lut_cells']:,} LUTs + {unpaired:,} registers not packed with the LUT "
                  f"that drives them.", "",
                  "| block | LUTs | registers |", "|---|---:|---:|"]
        for name, v in sorted(res["blocks"].items(), key=lambda kv: -kv[1]["luts"]):
            if v["luts"] or v["registers"]:
                lines.append(f"| {name} | {v['luts']:,.0f} | {v['registers']:,} |")
        lines.append("")
    if res.get("memories_in_logic"):
        lines += ["## Memory in logic", "",
                  "Memories Yosys's M9K rules did not take, by the module that holds them. A "
                  "`proc_rom` table is a constant table looked up by a signal without a clock "
                  "(an `Array` of constants): an M9K reads only on a clock edge, so Quartus too "
                  "builds these in LUTs; they are logic, not block RAM lost.", "",
                  "| module | memories | of them constant tables | bits |",
                  "|---|---:|---:|---:|"]
        lines += [f"| `{mod}` | {v['count']} | {v['tables']} | {v['bits']:,} |"
                  for mod, v in sorted(res["memories_in_logic"].items())]
        lines.append("")
    lines += ["## Caveats", ""] + [f"- {c}" for c in res["caveats"]] + [
             "- Not in the count: the platform's reset synchroniser (2 registers).",
             "- Quartus may pack the logger RAM differently from Yosys's M9K rules."]
    if res["notes"]:
        lines += ["", "## Notes", ""] + [f"- {n}" for n in res["notes"]]
    if "ice40" in res:
        f = res["ice40"]
        lines += ["", f"## iCE40 place and route ({f['device']}, {f['package']}, seed "
                      f"{f['seed']})", "", f"{f['note']}. Fmax {f['fmax_mhz']} MHz against a "
                      f"{f['clock_mhz']:g} MHz target ({'met' if f['met'] else 'not met'}).", "",
                  "| resource | used | total | use |", "|---|---:|---:|---:|"]
        lines += [_row(k, f[k]) for k in ("logic_cells", "lut4", "dff", "carry", "bram", "dsp")]
    md = out_dir / "resources.md"
    js = out_dir / "resources.json"
    md.write_text("\n".join(lines) + "\n")
    js.write_text(json.dumps({**res, **({"provenance": provenance} if provenance else {})},
                             indent=2, sort_keys=True, default=str) + "\n")
    return md, js


def build_parser():
    ap = cli.Parser(prog="python -m boards.area", description=__doc__.splitlines()[0])
    add_board_arguments(ap, "build/de0_nano")
    ap.add_argument("--no-ice40", action="store_true", help="skip the iCE40 place and route")
    ap.add_argument("--cycloneive", action="store_true",
                    help="also the slow all-soft-multiplier cycloneive run")
    return ap


def main(argv=None):
    return cli.run(build_parser(), _main, argv, with_provenance=True)


def _main(args, prov):
    design = board_design(args)
    with Progress("area (board)", unit="step", heartbeat=True, interval_s=15.0):
        res = board_resources(design.controller, pathlib.Path("build/area_board"),
                              design.board, design.core, include_cycloneive=args.cycloneive,
                              ice40=not args.no_ice40)
    res["design"]["design"] = design.describe()
    md, js = write_report(res, args.out, prov)
    print(md.read_text())
    print(f"wrote {md} and {js}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
