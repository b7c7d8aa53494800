"""``make bitstream``: build the board design for the DE0-Nano.

``python -m boards.build [--program] [--preset experiment] [--channels 1] [--sensor ext_adc]``

With Quartus available (``AMARANTH_ENV_QUARTUS`` set, or ``quartus_map`` etc. on PATH, as
Amaranth's Intel platform checks) it runs the Quartus flow into ``build/de0_nano/`` and produces
``adrc_board.sof``; ``--program`` then loads it over JTAG (``quartus_pgm``). Without Quartus it
writes the complete Quartus project there (Verilog, ``.qsf`` with the pin assignments, ``.sdc``
with the 50 MHz clock, the ``build_adrc_board.sh`` script and ``adrc_board_plan.zip``, the same
plan as an archive for a machine that has Quartus), says that Quartus is needed for the
bitstream, and exits 0.
"""

import argparse
import json
import pathlib
import sys

from boards.de0_nano import DE0NanoPlatform
from boards.top import De0NanoTop
from gen.config import PRESETS, preset

__all__ = ["NAME", "make_plan", "main"]

NAME = "adrc_board"
DEFAULT_OUT = "build/de0_nano"


def make_plan(cfg, **board_kwargs):
    """The platform build plan of the board design (nothing is run); returns (plan, top)."""
    top = De0NanoTop(cfg, **board_kwargs)
    plan = DE0NanoPlatform().build(top, name=NAME, do_build=False)
    return plan, top


def _parser():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="experiment", choices=sorted(PRESETS))
    ap.add_argument("--channels", type=int, default=1)
    ap.add_argument("--sensor", default="ext_adc", choices=("ext_adc", "onboard"))
    ap.add_argument("--out", default=DEFAULT_OUT)
    ap.add_argument("--program", action="store_true", help="program the board after building")
    return ap


def main(argv=None):
    args = _parser().parse_args(argv)
    cfg = preset(args.preset, channels=args.channels)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    plan, top = make_plan(cfg, sensor=args.sensor)
    plan.extract(out)
    zip_path = out / f"{NAME}_plan.zip"
    plan.archive(zip_path)
    (out / f"{NAME}_board.json").write_text(json.dumps(top.board.describe(), indent=2) + "\n")
    print(f"wrote the Quartus project to {out}/ ({', '.join(sorted(plan.files))}) "
          f"and {zip_path}")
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
    if args.program:
        platform.toolchain_program(products, NAME)
        print("programmed the DE0-Nano over JTAG")
    return 0


if __name__ == "__main__":
    sys.exit(main())
