"""``make bitstream``: build the board design for the DE0-Nano (or, with ``--board
icebreaker``, the open iCEBreaker flow of :mod:`boards.icebreaker`).

``python -m boards.build [--board de0_nano|icebreaker] [--program] [--design FILE | --preset
experiment] [--channels N] [--sensor ext_adc]``

With Quartus available (``AMARANTH_ENV_QUARTUS`` set, or ``quartus_map`` etc. on PATH, as
Amaranth's Intel platform checks) it runs the Quartus flow into ``build/de0_nano/`` and produces
``adrc_board.sof``; ``--program`` then loads it over JTAG (``quartus_pgm``). Without Quartus it
writes the complete Quartus project there (Verilog, ``.qsf`` with the pin assignments, ``.sdc``
with the 50 MHz clock, the ``build_adrc_board.sh`` script and ``adrc_board_plan.zip``, the same
plan as an archive for a machine that has Quartus), says that Quartus is needed for the
bitstream, and exits 0.

Timing constraints (``.sdc``): the platform's 50 MHz clock, plus :func:`io_constraints`: the
clock's uncertainty, and every other pin cut from timing analysis, because each is slow or
asynchronous by design (the UART input passes a two-register synchroniser, the SPI ADC's SCLK
is a register output at clk/(2 sclk_div) whose data the design samples several cycles after the
edge, the PWM/H-bridge outputs and LEDs are registered levels with microsecond-scale
meaning). With Quartus, the flow reads the timing analyser's report (:func:`sta_summary`),
prints Fmax and the worst setup slack, and fails (exit 1) on a negative slack.
"""

import json
import pathlib
import re
import sys

from boards import icebreaker
from boards.de0_nano import DE0NanoPlatform
from boards.top import De0NanoTop
from gen import cli, design_file
from hdl._validating import check_only

__all__ = ["NAME", "BOARDS", "make_plan", "io_constraints", "sta_summary", "main"]

NAME = "adrc_board"
DEFAULT_OUT = "build/de0_nano"


def _pins(qsf):
    """The top-level pins a ``.qsf`` assigns locations to."""
    return sorted(set(re.findall(r'set_location_assignment\s+-to\s+"?([^\s"]+)"?', qsf)))


def io_constraints(qsf, clock):
    """SDC lines beyond the clock: uncertainty, and the board's pins other than ``clock`` cut
    from timing (see the module docstring for why each is slow or asynchronous)."""
    lines = ["derive_clock_uncertainty",
             "# Board I/O: asynchronous or slow by design (UART synchronised, SPI at clk/16,",
             "# registered PWM and LED levels): not timed against the 50 MHz clock."]
    for pin in _pins(qsf):
        if pin != clock:
            lines.append(f'set_false_path -from [get_ports "{pin}"]')
            lines.append(f'set_false_path -to [get_ports "{pin}"]')
    return "\n".join(lines)


def make_plan(cfg, board=None, core=None):
    """The platform build plan of the board design (nothing is run); returns (plan, top).

    The ``.sdc`` gets :func:`io_constraints` (a first plan gives the pin names)."""
    top = De0NanoTop(cfg, board, core)
    platform = DE0NanoPlatform()
    first = platform.build(top, name=NAME, do_build=False)
    clock = re.search(r'create_clock .*\[get_ports "([^"]+)"\]', first.files[f"{NAME}.sdc"])[1]
    extra = io_constraints(first.files[f"{NAME}.qsf"], clock)
    top = De0NanoTop(cfg, board, core)
    plan = DE0NanoPlatform().build(top, name=NAME, do_build=False, add_constraints=extra)
    return plan, top


def _tables(text, title):
    """Rows (lists of cells) of every report table whose title contains ``title``."""
    out, lines = [], text.splitlines()
    for i, line in enumerate(lines):
        if line.startswith(";") and title in line:
            rows, j = [], i + 1
            while j < len(lines) and (lines[j].startswith(";") or lines[j].startswith("+")):
                if lines[j].startswith(";"):
                    rows.append([c.strip() for c in lines[j].strip().strip(";").split(";")])
                j += 1
            out.append((line.strip(" ;"), rows[1:]))         # rows[0] is the header
    return out


def sta_summary(report):
    """Fmax and worst setup slack from a Quartus timing analyser report (``<name>.sta.rpt``).

    Returns
    -------
    dict
        ``fmax_mhz``: {model: {clock: MHz}} from every "Fmax Summary" table;
        ``setup_slack_ns``: {model: {clock: ns}} from every "Setup Summary"; ``worst_fmax_mhz``
        and ``worst_setup_slack_ns`` over all models and clocks (None if the report has none).
    """
    fmax, slack = {}, {}
    for title, rows in _tables(report, "Fmax Summary"):
        model = title.replace("Fmax Summary", "").strip()
        for row in rows:
            fmax.setdefault(model, {})[row[2]] = float(row[0].split()[0])
    for title, rows in _tables(report, "Setup Summary"):
        model = title.replace("Setup Summary", "").strip()
        for row in rows:
            slack.setdefault(model, {})[row[0]] = float(row[1])
    all_f = [v for d in fmax.values() for v in d.values()]
    all_s = [v for d in slack.values() for v in d.values()]
    return {"fmax_mhz": fmax, "setup_slack_ns": slack,
            "worst_fmax_mhz": min(all_f) if all_f else None,
            "worst_setup_slack_ns": min(all_s) if all_s else None}


#: The boards ``--board`` builds: the DE0-Nano (Quartus) and the open iCEBreaker flow.
BOARDS = ("de0_nano", "icebreaker")


def add_board_arguments(ap, default_out):
    """``--design``/``--preset``, ``--channels``, ``--sensor`` and ``--out`` of the board
    programs (``boards.build``, ``boards.area``); ``--channels`` and ``--sensor`` override the
    design's."""
    design_file.add_design_arguments(ap, default_preset="experiment")
    ap.add_argument("--channels", type=cli.int_range(1, 8, note="gen.config"), default=None,
                    help="override the design's channels")
    ap.add_argument("--sensor", default=None, type=cli.choice("ext_adc", "onboard"),
                    help="override the design's ADC (ext_adc reads one channel)")
    ap.add_argument("--out", default=default_out, type=cli.output_dir())


def board_design(args):
    """The :class:`gen.design_file.DesignFile` of :func:`add_board_arguments`' options, checked
    by the board's own checks (the board is constructed, not built):
    :class:`gen.cli.UsageError` naming them."""
    design = design_file.resolve_design(args, overrides=(
        ("--channels", "controller", "channels", args.channels),
        ("--sensor", "board", "sensor", args.sensor)))
    with cli.usage_errors(design.source):
        check_only(De0NanoTop, design.controller, design.board, design.core)
    return design


def build_parser():
    ap = cli.Parser(prog="python -m boards.build", description=__doc__.splitlines()[0])
    ap.add_argument("--board", default="de0_nano", type=cli.choice(*BOARDS),
                    help="de0_nano (Quartus) or icebreaker (open tools, .bin)")
    add_board_arguments(ap, DEFAULT_OUT)
    ap.add_argument("--program", action="store_true", help="program the board after building")
    return ap


def _icebreaker(args):
    """``--board icebreaker``: the open flow to ``adrc_board.bin`` (:mod:`boards.icebreaker`)."""

    out = pathlib.Path(args.out if args.out != DEFAULT_OUT else icebreaker.DEFAULT_OUT)
    design = design_file.resolve_design(args)
    # the iCEBreaker's 12 MHz clock: the 48 us tick is TICK_CYCLES of it
    cfg = design.controller.replace(clock_hz=icebreaker.CLOCK_HZ)
    res = icebreaker.build(cfg, out, core=design.core)
    print(f"built {res['bin']} ({res['bin_bytes']:,} bytes); nextpnr Fmax "
          f"{res['fmax_mhz']} MHz against 12 MHz ({'met' if res['met'] else 'NOT met'}); "
          f"{res['tick_cycles']} cycles per 48 us tick")
    if args.program:
        print("--program: load it with iceprog (ICEPROG=...), e.g. iceprog " + res["bin"])
    return 0 if res["met"] else 1


def main(argv=None):
    return cli.run(build_parser(), _main, argv, with_provenance=True)


def _main(args, prov):
    if args.board == "icebreaker":
        if args.sensor not in (None, "ext_adc") or args.channels not in (None, 1):
            raise cli.UsageError(f"--board icebreaker --channels {args.channels} --sensor "
                                 f"{args.sensor}: the iCEBreaker build has one channel and the "
                                 f"external ADC (--channels 1 --sensor ext_adc)")
        return _icebreaker(args)
    design = board_design(args)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    plan, top = make_plan(design.controller, design.board, design.core)
    plan.extract(out)
    zip_path = out / f"{NAME}_plan.zip"
    plan.archive(zip_path)
    (out / f"{NAME}_board.json").write_text(json.dumps(
        {**top.board.describe(), "design": design.describe(), "provenance": prov},
        indent=2, default=str) + "\n")
    print(f"wrote the Quartus project to {out}/ ({', '.join(sorted(plan.files))}) "
          f"and {zip_path}; design {design.source}, hash {design.hash}")
    platform = DE0NanoPlatform()
    if not platform.has_required_tools():
        print(f"Quartus is needed for the bitstream: none found (set AMARANTH_ENV_QUARTUS or put "
              f"{', '.join(platform.required_tools)} on PATH), so no .sof was built. Run "
              f"build_{NAME}.sh in {out}/ on a machine with Quartus.")
        if args.program:
            print("--program ignored: there is no bitstream to program.")
        return 0
    products = plan.execute_local(out)
    print(f"built {out / (NAME + '.sof')}")
    timing = sta_summary((out / f"{NAME}.sta.rpt").read_text())
    print(f"Quartus timing: Fmax {timing['worst_fmax_mhz']} MHz (worst model and clock), worst "
          f"setup slack {timing['worst_setup_slack_ns']} ns")
    if timing["worst_setup_slack_ns"] is None or timing["worst_setup_slack_ns"] < 0:
        print("FAIL: the design does not meet the 50 MHz clock (negative or no setup slack)",
              file=sys.stderr)
        return 1
    if args.program:
        platform.toolchain_program(products, NAME)
        print("programmed the DE0-Nano over JTAG")
    return 0


if __name__ == "__main__":
    sys.exit(main())
