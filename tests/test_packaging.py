"""The package's metadata: each console script of ``pyproject.toml`` resolves to a ``main(argv)``
whose ``--help`` exits 0, and the lock files ``requirements/*.txt`` hold every exact pin of
``pyproject.toml`` with hashes for every package (a pin changed without ``scripts/lock`` fails
here, before set-up would install the old version)."""

import importlib
import inspect
import pathlib
import re
import tomllib

import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]
PROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
SCRIPTS = PROJECT["scripts"]
#: The lock file of each job (scripts/setup.sh JOB) and the requirements it locks.
LOCKS = {"main": PROJECT["dependencies"],
         **{extra: PROJECT["dependencies"] + reqs
            for extra, reqs in PROJECT["optional-dependencies"].items()}}


def _locked(path):
    """``{name: (version, number of hashes)}`` of a ``uv pip compile --generate-hashes`` file."""
    out = {}
    name = None
    for line in path.read_text().splitlines():
        m = re.match(r"^([A-Za-z0-9_.\-]+)==(\S+)", line)
        if m:
            name = m.group(1).lower().replace("_", "-")
            out[name] = (m.group(2), 0)
        elif name and line.strip().startswith("--hash=sha256:"):
            out[name] = (out[name][0], out[name][1] + 1)
    return out


@pytest.mark.parametrize("script", sorted(SCRIPTS))
def test_console_script_resolves_and_helps(script, capsys):
    module, func = SCRIPTS[script].split(":")
    main = getattr(importlib.import_module(module), func)
    assert "argv" in inspect.signature(main).parameters, f"{module}.{func} takes no argv"
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    assert "usage:" in capsys.readouterr().out


def test_every_job_has_a_lock_file():
    assert sorted(p.stem for p in (REPO / "requirements").glob("*.txt")) == \
        sorted([*LOCKS, "build"])


@pytest.mark.parametrize("job", sorted(LOCKS))
def test_lock_holds_the_exact_pins_with_hashes(job):
    locked = _locked(REPO / "requirements" / f"{job}.txt")
    assert locked, job
    unhashed = [name for name, (_, hashes) in locked.items() if hashes == 0]
    assert not unhashed, f"{job}: no hashes for {unhashed}"
    for req in LOCKS[job]:
        m = re.match(r"^([A-Za-z0-9_.\-]+)(\[[^\]]*\])?\s*(==)?\s*([^,;\s]*)", req)
        name = m.group(1).lower().replace("_", "-")
        assert name in locked, f"{job}: {name} is not locked"
        if m.group(3):
            assert locked[name][0] == m.group(4), f"{job}: {name} locked at {locked[name][0]}"
