"""Fixtures shared by the test modules (pytest finds this file; nothing imports it).

Helpers that tests call directly are plain modules under ``tests/helpers/`` (imported as
``tests.helpers.<module>``: ``tests`` is a namespace package on the rootdir, which pyproject's
``pythonpath = ["."]`` puts on ``sys.path``).
"""

import json
import os
import resource

import pytest

from sim.rtl.cache import REPO


@pytest.fixture(scope="session")
def build_root():
    """``build/tests/``: the RTL tests' build caches, kept between sessions.

    Builds in it are named by :func:`sim.rtl.cache.content_key` and locked, so parallel workers
    and later sessions share them (a Verilator build costs 30-150 s; a rebuild only follows a
    change of what the key covers).
    """
    root = REPO / "build" / "tests"
    root.mkdir(parents=True, exist_ok=True)
    return root


#: The suite's longest tests (node-id prefixes), roughly longest first by the CPU log of a clean
#: clone's run (``make test-cpu``, ``scripts/test_cpu.py``; a test that builds a cached design
#: pays the build, so the order moves as builds get cheaper: the figures are in the log, not
#: here). Sorted to the front of the collection, so that pytest-xdist starts them first and
#: hands the short tests out behind them; otherwise collection order (tests/sim last) left one
#: worker running the long ones at the end. A test missing here only runs in collection order.
SLOW_FIRST = (
    "tests/hdl/test_board.py::test_whole_board_closed_loop[verilator]",
    "tests/hdl/test_core_rtl.py::test_equality_simulation_preset[verilator-random",
    "tests/sim/test_runs.py::test_cocotb_closed_loop_both_transports[verilator]",
    "tests/sim/rtl/test_waves.py::test_board_sim_fst_has_a_matching_gtkw",
    "tests/sim/test_board_sim.py::test_three_channels_onboard_adc_in_process",
    "tests/sim/test_board_sim.py::test_load_gains_over_the_uart",
    "tests/hdl/test_core_rtl.py::test_equality_simulation_preset[icarus-random",
    "tests/hdl/test_core.py::test_runtime_gains_equal_model",
    "tests/sim/test_board_sim.py::test_experiment_through_the_pty",
    "tests/sim/experiments/test_runner.py::test_workers_build_the_rtl_of_a_sweep",
    "tests/hdl/test_core.py::test_core_amaranth_sim_equals_model[loop",
    "tests/sim/test_digests.py::test_verilog_equals_the_fixture",
    # after the three-channel board test above, whose fast build it shares (not beside it: one
    # worker would wait for the other's build)
    "tests/sim/test_board_gating.py::test_fast_board_drives_every_pin_on_every_cycle_as_the_"
    "cycle_by_cycle_build[3ch",
    "tests/sim/test_runs.py::test_harness_closed_loop_true_tick",
    "tests/sim/test_runs.py::test_harness_strobed_ticks_same_loop",
    "tests/hdl/test_core_rtl.py::test_equality_simulation_preset[icarus-corner",
    "tests/sim/rtl/test_waves.py::test_cosim_fst_has_a_matching_gtkw",
    "tests/hdl/test_core_rtl.py::test_equality_simulation_preset[icarus-loop",
    "tests/hdl/test_formal.py::test_property_holds[core_cover_sequencer]",
    "tests/hdl/test_core_rtl.py::test_equality_sweep",
    "tests/hdl/test_core_formal.py::test_inputs_property_catches_a_refused_tick",
    "tests/sim/test_runs.py::test_cocotb_closed_loop_both_transports[icarus]",
    "tests/hdl/test_formal.py::test_property_holds[core_writeback]",
    "tests/hdl/test_core_rtl.py::test_outputs_do_not_depend_on_tick_divider",
    "tests/sim/experiments/test_robustness.py::test_robustness_map",
    "tests/sim/experiments/test_runner.py::test_dask_cluster",
    "tests/hdl/test_board.py::test_whole_board_closed_loop[icarus]",
    "tests/hdl/test_core_formal.py::test_inputs_first_operations",
    "tests/hdl/test_formal.py::test_property_holds[core_cover_datapath]",
    "tests/hdl/test_formal.py::test_lockup_property_catches",
    "tests/hdl/test_formal.py::test_property_holds[core_timing_one_channel]",
    "tests/hdl/test_core_formal.py::test_idle_property_catches",
)



def _slow_rank(nodeid):
    for rank, prefix in enumerate(SLOW_FIRST):
        if nodeid.startswith(prefix):
            return rank
    return len(SLOW_FIRST)


#: Per-test cap of the soak runs (make soak), over pyproject's ``timeout`` for every other test:
#: the longest soak, the Icarus one, took 51 min on a loaded machine (README).
SOAK_TIMEOUT_S = 4 * 3600


def pytest_collection_modifyitems(config, items):
    """The tests of :data:`SLOW_FIRST` first, in its order; the others after, in collection
    order (a stable sort: every worker sorts its collection the same way). Soak tests get
    :data:`SOAK_TIMEOUT_S` (pytest-timeout) unless they carry a timeout of their own."""
    items.sort(key=lambda item: _slow_rank(item.nodeid))
    for item in items:
        if item.get_closest_marker("soak") and not item.get_closest_marker("timeout"):
            item.add_marker(pytest.mark.timeout(SOAK_TIMEOUT_S))


def pytest_configure(config):
    """pytest-xdist's load scheduling sends each worker a contiguous quarter of its share of the
    collection up front: with the long tests first, one worker would get all of them. One test
    at a time (``--maxschedchunk 1``; each worker keeps two queued) lets the first free worker
    take the next one, longest first. An explicit ``--maxschedchunk`` wins."""
    if getattr(config.option, "maxschedchunk", "absent") is None:
        config.option.maxschedchunk = 1


#: ``ADRC_TEST_CPU=FILE``: each test's CPU seconds (this process and the subprocesses it waited
#: for: simulators, compilers, solvers), one JSON line per test appended to FILE. The suite's
#: cost by test ID is CPU time, not wall time: wall time on a shared 2-core machine measures
#: the neighbours.
CPU_LOG = os.environ.get("ADRC_TEST_CPU")


def _cpu_s():
    own, children = (resource.getrusage(who) for who in (resource.RUSAGE_SELF,
                                                          resource.RUSAGE_CHILDREN))
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    if not CPU_LOG:
        yield
        return
    start = _cpu_s()
    yield
    with open(CPU_LOG, "a") as fh:
        fh.write(json.dumps({"test": item.nodeid, "cpu_s": round(_cpu_s() - start, 3)}) + "\n")
