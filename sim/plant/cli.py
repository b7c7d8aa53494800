"""Studies of the MuJoCo plant: workspace, substep convergence, step time (python -m sim.plant).

``--workspace`` prints the kinematic workspace figures quoted in the model README,
``--convergence`` the largest slider error per substep count against 96 substeps, ``--bench``
the wall time of one plant step (:mod:`sim.plant.studies`).
"""

from gen import cli
from sim.plant.studies import bench, convergence_study, workspace_report

__all__ = ["build_parser", "main"]


def build_parser():
    parser = cli.Parser(prog="python -m sim.plant", description=__doc__.splitlines()[0])
    parser.add_argument("--workspace", action="store_true", help="kinematic workspace figures")
    parser.add_argument("--convergence", action="store_true", help="substep convergence study")
    parser.add_argument("--bench", action="store_true", help="time per Plant.step")
    return parser


def main(argv=None):
    return cli.run(build_parser(), _main, argv)


def _main(args):
    if args.workspace:
        for key, value in workspace_report().items():
            print(f"{key}: {value}")
    if args.convergence:
        for model in ("manipulator", "single"):
            for amplitude in (3.0, 12.0):
                study = convergence_study(amplitude_volts=amplitude, model=model)
                print(f"{model}, {amplitude} V sines, max |q - q(96 substeps)| in um:")
                print("  " + "  ".join(f"{n}: {1e6 * e:.3f}" for n, e in study.items()))
    if args.bench:
        for model in ("manipulator", "single"):
            print(f"{model}: {1e6 * bench(model=model):.1f} us per Plant.step")


if __name__ == "__main__":
    raise SystemExit(main())
