"""The command-line layer (:mod:`gen.cli`) on every program of the project.

The parser walk finds the programs itself (every module of ``gen``, ``hdl``, ``boards`` and
``sim`` with a ``__main__`` block must have ``build_parser()`` returning a :class:`gen.cli.Parser`)
and every option of every command and subcommand: each option that takes a value must declare
what it allows (a :class:`gen.cli.ArgType`), unless :data:`UNDECLARED` lists it with a reason.
Each value the type says it refuses (just outside the range, NaN, inf, not a number, a missing,
empty or malformed file, ...) must end the parse with exit 2 and one ``error:`` line naming the
option; each edge inside must parse. Only the parser runs: nothing is built.

Then the checks across options and the run-time failures a user causes (no such port, nothing
at a socket URL, a board that does not answer, an unreachable Dask scheduler, a missing tool):
one ``error:`` line each, exit 2 and exit 1, fast.
"""

import argparse
import ast
import contextlib
import importlib
import io
import json
import pathlib
import subprocess
import sys

import pytest

from gen import cli

REPO = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("gen", "hdl", "boards", "sim")

#: Modules with a ``__main__`` block that are not programs, and why.
NOT_PROGRAMS = {
    "sim.experiments.runner": "its __main__ block only says to use python -m sim.experiments",
}

#: ``(program, option)`` pairs that take a value without a declared range or set, and why.
UNDECLARED: dict[tuple[str, str], str] = {}


def _module_of(path):
    return ".".join(path.relative_to(REPO).with_suffix("").parts)


def program_modules():
    """Every module with a ``__main__`` block (``__main__.py`` files are checked apart)."""
    found = []
    for package in PACKAGES:
        for path in sorted((REPO / package).rglob("*.py")):
            if path.name == "__main__.py":
                continue
            tree = ast.parse(path.read_text())
            if any(isinstance(node, ast.If) and "__main__" in ast.unparse(node.test)
                   for node in tree.body):
                found.append(_module_of(path))
    return [m for m in found if m not in NOT_PROGRAMS]


def commands(parser, prefix=()):
    """``(argv prefix, parser)`` of a parser and of each of its subcommands."""
    yield list(prefix), parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from commands(sub, (*prefix, name))


def _parse(parser, argv):
    """``(exit code or None, stderr)`` of parsing ``argv``."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            parser.parse_args(argv)
        except SystemExit as exc:
            return exc.code, err.getvalue()
    return None, err.getvalue()


def _value_args(action, value):
    if isinstance(action.nargs, int) and action.nargs > 1:
        return [action.option_strings[-1], *[value] * action.nargs]
    return [f"{action.option_strings[-1]}={value}"]


def _required(parser, tmp, skip):
    """Arguments that satisfy the command's required options but ``skip`` (a good value)."""
    argv = []
    for action in parser._actions:
        if action.required and action.option_strings and action is not skip:
            if action.nargs == 0:
                argv.append(action.option_strings[-1])
            else:
                argv += _value_args(action, action.type.good_values(tmp)[0])
    return argv


def test_every_program_has_a_parser_of_the_layer():
    modules = program_modules()
    assert "sim.cosim" in modules and "boards.host.tool" in modules
    for name in modules:
        module = importlib.import_module(name)
        assert hasattr(module, "build_parser"), f"{name} has a __main__ but no build_parser()"
        parser = module.build_parser()
        assert isinstance(parser, cli.Parser), name
        assert parser.prog == f"python -m {name}".removesuffix(".cli"), parser.prog
    # A package's __main__ runs the main of a module with a parser.
    for path in (p for package in PACKAGES for p in (REPO / package).rglob("__main__.py")):
        tree = ast.parse(path.read_text())
        sources = [node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)
                   and any(a.name == "main" for a in node.names)]
        assert sources and all(hasattr(importlib.import_module(m), "build_parser")
                               for m in sources), path


def test_every_option_declares_its_range_and_refuses_values_outside(tmp_path, capsys):
    n_commands = n_options = n_values = 0
    undeclared, failures = [], []
    for name in program_modules():
        for prefix, parser in commands(importlib.import_module(name).build_parser()):
            n_commands += 1
            assert parser.format_help().startswith(f"usage: {parser.prog} ")
            for action in parser._actions:
                if not action.option_strings or action.nargs == 0:
                    continue        # positionals (subcommands) and flags take no value
                option = action.option_strings[-1]
                if not isinstance(action.type, cli.ArgType):
                    if (name, option) not in UNDECLARED:
                        undeclared.append(f"{name} {' '.join(prefix)} {option}")
                    continue
                n_options += 1
                others = _required(parser, tmp_path, action)
                for bad in action.type.bad_values(tmp_path):
                    n_values += 1
                    argv = [*others, *_value_args(action, bad)]
                    code, err = _parse(parser, argv)
                    lines = err.strip().splitlines()
                    if (code != 2 or len(lines) != 1 or not lines[0].startswith("error: ")
                            or not any(o in lines[0] for o in action.option_strings)):
                        failures.append(f"{name} {prefix} {argv}: exit {code}, stderr {err!r}")
                for good in action.type.good_values(tmp_path):
                    n_values += 1
                    argv = [*others, *_value_args(action, good)]
                    code, err = _parse(parser, argv)
                    if code is not None:
                        failures.append(f"{name} {prefix} {argv}: refused an allowed value: "
                                        f"{err!r}")
    with capsys.disabled():
        print(f"\nparser walk: {n_commands} commands, {n_options} options with a declared "
              f"range, {n_values} values tried; {len(UNDECLARED)} allowed undeclared")
    assert not undeclared, "options without a declared range: " + "; ".join(undeclared)
    assert not failures, "\n".join(failures[:20])
    assert n_commands >= 19 and n_options >= 100


def test_help_shows_a_commands_own_options_only():
    from sim.experiments.cli import build_parser
    subs = dict((tuple(p), s) for p, s in commands(build_parser()))
    table5 = subs[("table5",)].format_help()
    robustness = subs[("robustness",)].format_help()
    assert "--impulse" in table5 and "--frictions" not in table5
    assert "--frictions" in robustness and "--impulse" not in robustness
    assert "--moving-mass-g" not in table5 and "--coulomb-n" not in robustness
    assert subs[("table4",)].prog == "python -m sim.experiments table4"


@pytest.mark.parametrize("module, argv, option", [
    ("sim.cosim", ["--maneuver-ms", "1", "--fst-ticks", "120"], "--fst-ticks 120"),
    ("sim.cosim", ["--sim", "icarus", "--tick-divider", "5"], "--tick-divider 5"),
    ("sim.cosim", ["--tick-divider", "300"], "--tick-divider 300"),
    ("hdl.emit", ["--tick-divider", "5"], "--tick-divider 5"),
    ("hdl.emit", ["--bare", "--tick-divider", "2400"], "--tick-divider 2400"),
    ("boards.build", ["--channels", "2", "--sensor", "ext_adc"],
     "--channels 2 --sensor ext_adc on preset experiment"),
    ("boards.area", ["--channels", "3", "--sensor", "ext_adc"],
     "--channels 3 --sensor ext_adc on preset experiment"),
    ("sim.board_sim", ["--log-bits", "8"], "--log-bits 8 on preset experiment"),
    ("boards.host.tool", ["--port", "loop://", "--load-gains", "wc=-5"], "--load-gains"),
    ("boards.host.tool", ["--port", "loop://", "--baud", "20e6"], "--baud 2e+07"),
    ("boards.host.tool", ["--port", "loop://", "--trials", "2", "--target", "1"], "--trials"),
    ("sim.experiments.cli", ["table5", "--payload-g", "50"], "--payload-g 50"),
    ("sim.experiments.cli", ["table4", "--scheduler", "tcp://h:1"], "--scheduler tcp://h:1"),
    ("sim.board_sim", ["--fst", "x.fst"], "--fst"),
])
def test_checks_across_options_are_one_line_exit_2_before_anything_runs(
        module, argv, option, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)         # whatever would be written lands here: nothing must be
    with pytest.raises(SystemExit) as exc:
        importlib.import_module(module).main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {option}"), err
    assert list(tmp_path.iterdir()) == []


def test_a_cosim_maneuvers_file_that_does_not_fit_is_refused(tmp_path, capsys):
    from sim import cosim
    path = tmp_path / "late.json"
    path.write_text(json.dumps([{"targets_mm": [0, 0, 0], "start_ms": 5000.0},
                                {"targets_mm": [1, 1, 1], "start_ms": 200_000.0}]))
    with pytest.raises(SystemExit) as exc:
        cosim.main(["--maneuvers", str(path), "--out", str(tmp_path / "out")])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: --maneuvers {path}: the run would take ") and "ticks <=" in err
    assert not (tmp_path / "out").exists()


# --- failures at run time: one line, exit 1 -----------------------------------------------------


def _one_error_line(capsys, starts):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(starts), err
    return err[0]


@pytest.mark.parametrize("port, says", [
    ("/dev/no-such-adrc-port", "cannot open it"),
    ("socket://localhost:1", "cannot open it"),
    ("loop://", "the board does not answer"),        # a port where nothing answers
])
def test_host_tool_on_a_port_without_a_board(port, says, capsys):
    from boards.host import tool
    assert tool.main(["--port", port, "--status"]) == 1
    assert says in _one_error_line(capsys, f"error: --port {port}: ")


def test_an_unreachable_scheduler_fails_fast(tmp_path, capsys):
    from sim.experiments.cli import main
    assert main(["table4", "--executor", "dask", "--scheduler", "tcp://127.0.0.1:1",
                 "--connect-timeout-s", "2", "--out", str(tmp_path / "out")]) == 1
    assert "cannot reach it" in _one_error_line(capsys, "error: --scheduler tcp://127.0.0.1:1")
    assert not (tmp_path / "out").exists()


def test_run_policy_usage_user_missing_tool_and_debug(capsys):
    parser = cli.Parser(prog="python -m demo")
    parser.add_argument("--n", type=cli.int_range(1, 3, note="why"), default=1)

    def body_raising(error):
        def body(args):
            raise error
        return body

    with pytest.raises(SystemExit) as exc:
        cli.run(parser, body_raising(cli.UsageError("--n 2: not with --m")), [])
    assert exc.value.code == 2
    _one_error_line(capsys, "error: --n 2: not with --m")
    assert cli.run(parser, body_raising(cli.UserError("no board: plug it in")), []) == 1
    _one_error_line(capsys, "error: no board: plug it in")
    missing = FileNotFoundError(2, "No such file or directory", "no-such-tool-adrc")
    assert cli.run(parser, body_raising(missing), []) == 1
    assert "no-such-tool-adrc is not installed" in _one_error_line(capsys, "error: ")
    with pytest.raises(cli.UserError):
        cli.run(parser, body_raising(cli.UserError("x")), ["--debug"])
    with pytest.raises(SystemExit) as exc:
        cli.run(parser, lambda args: 0, ["--n", "4"])
    assert exc.value.code == 2
    assert _one_error_line(capsys, "error: --n: ").startswith(
        "error: --n: n = 4 is out of range: allowed 1 <= n <= 3 (why)")
    assert cli.run(parser, lambda args: args.n, ["--n", "3"]) == 3
    seen = {}
    assert cli.run(parser, lambda args, prov: seen.update(prov), ["--n", "2"],
                   with_provenance=True) == 0
    assert seen["command"] == "python -m demo --n 2"


def test_version_and_provenance():
    out = io.StringIO()
    parser = cli.Parser(prog="python -m demo")
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as exc:
        parser.parse_args(["--version"])
    assert exc.value.code == 0
    assert out.getvalue().startswith("python -m demo ") and "commit " in out.getvalue()
    prov = cli.provenance(["--n", "2"], "python -m demo")
    assert prov["command"] == "python -m demo --n 2" and prov["argv"] == ["--n", "2"]
    assert isinstance(prov["dirty"], bool) and "numpy" in prov["tool_versions"]
    assert prov["tool_versions"]["numpy"] is not None


def test_programs_from_a_shell_one_line_and_their_exit_codes(tmp_path):
    def run(*argv):
        return subprocess.run([sys.executable, "-m", *argv], cwd=REPO, capture_output=True,
                              text=True, timeout=120)
    bad = run("sim.cosim", "--maneuver-ms", "1e9", "--out", str(tmp_path / "c"))
    assert bad.returncode == 2 and bad.stderr.startswith("error: --maneuver-ms: ")
    assert len(bad.stderr.strip().splitlines()) == 1 and not (tmp_path / "c").exists()
    silent = run("boards.host.tool", "--port", "loop://")
    assert silent.returncode == 1 and len(silent.stderr.strip().splitlines()) == 1
    debug = run("boards.host.tool", "--port", "loop://", "--debug")
    assert debug.returncode == 1 and "Traceback" in debug.stderr
    usage = run("sim.experiments", "table4", "--help")
    assert usage.returncode == 0 and usage.stdout.startswith(
        "usage: python -m sim.experiments table4 ")
