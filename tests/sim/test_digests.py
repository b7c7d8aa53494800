"""The digest fixture (``make digests``): what a refactor of the core must leave unchanged.

``tests/fixtures/digests.json`` was produced on the commit before the engine refactor; the core's
Verilog in every enumerated configuration must still hash to it (slow tier), and so must the
closed-loop runs (cosim trace, Table IV/V chunks: soak tier, several minutes).
"""

import json

import pytest

from sim import digests
from sim.rtl.cache import REPO

FIXTURE = REPO / "tests" / "fixtures" / "digests.json"


def _stored():
    return json.loads(FIXTURE.read_text())


def test_compare_names_every_moved_digest():
    stored = _stored()
    now = json.loads(json.dumps(stored))
    assert digests.compare(now, stored) == []
    name = sorted(now["verilog"])[0]
    now["verilog"][name] = "0" * 64
    del now["cosim"]["trace_sha256"]
    now["table4"]["rtl"] = now["table4"]["rtl"][:1]
    assert sorted(digests.compare(now, stored)) == ["cosim/trace_sha256", "table4/rtl",
                                                    f"verilog/{name}"]


def test_fixture_covers_every_enumerated_configuration():
    stored = _stored()
    assert sorted(stored["verilog"]) == sorted(digests.VERILOG_CONFIGS)
    assert sum(k.startswith("default/") for k in stored["verilog"]) == 18
    assert sum(k.startswith("slow_fabric/") for k in stored["verilog"]) == 16


@pytest.mark.slow
def test_verilog_equals_the_fixture(tmp_path):
    now = {"verilog": digests.verilog_digests(tmp_path, log=lambda line: None)}
    assert digests.compare(now, _stored()) == []


@pytest.mark.soak
def test_closed_loop_runs_equal_the_fixture(tmp_path):
    now = {"cosim": {"trace_sha256": digests.cosim_digest(tmp_path / "build",
                                                          log=lambda line: None)},
           **digests.experiment_digests(tmp_path / "build", log=lambda line: None)}
    assert digests.compare(now, _stored()) == []
