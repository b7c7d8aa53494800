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


#: The suite's longest tests (node-id prefixes), longest first: ``make test`` on 2 cores shared
#: with other jobs, setup included (a test that builds a cached design pays the build). Sorted
#: to the front of the collection, so that pytest-xdist starts them first and hands the short
#: tests out behind them; otherwise collection order (tests/sim last) left one worker running
#: the long ones at the end. A test missing here only runs in collection order.
SLOW_FIRST = (
    "tests/hdl/test_board.py::test_whole_board_closed_loop[verilator]",              # 172 s
    "tests/hdl/test_core_rtl.py::test_equality_simulation_preset[verilator-random",  # 148 s
    "tests/sim/test_runs.py::test_cocotb_closed_loop_both_transports[verilator]",    # 120 s
    "tests/sim/rtl/test_waves.py::test_board_sim_fst_has_a_matching_gtkw",           # 98 s
    "tests/sim/test_board_sim.py::test_three_channels_onboard_adc_in_process",       # 73 s
    "tests/sim/test_board_sim.py::test_load_gains_over_the_uart",                    # 71 s
    "tests/hdl/test_core_rtl.py::test_equality_simulation_preset[icarus-random",     # 68 s
    "tests/hdl/test_core.py::test_runtime_gains_equal_model",                        # 66 s
    "tests/sim/test_board_sim.py::test_experiment_through_the_pty",                  # 62 s
    "tests/sim/experiments/test_runner.py::test_workers_build_the_rtl_of_a_sweep",   # 56 s
    "tests/hdl/test_core.py::test_core_amaranth_sim_equals_model[loop",              # 50 s
    "tests/sim/test_digests.py::test_verilog_equals_the_fixture",                    # 47 s
    "tests/sim/test_runs.py::test_harness_closed_loop_true_tick",                    # 46 s
    "tests/sim/test_runs.py::test_harness_strobed_ticks_same_loop",                  # 43 s
    "tests/hdl/test_core_rtl.py::test_equality_simulation_preset[icarus-corner",     # 42 s
    "tests/sim/rtl/test_waves.py::test_cosim_fst_has_a_matching_gtkw",               # 39 s
    "tests/hdl/test_core_rtl.py::test_equality_simulation_preset[icarus-loop",       # 35 s
    "tests/hdl/test_formal.py::test_property_holds[core_cover_sequencer]",           # 35 s
    "tests/hdl/test_core_rtl.py::test_equality_sweep",                               # 23-35 s
    "tests/hdl/test_core_formal.py::test_inputs_property_catches_a_refused_tick",    # 32 s
    "tests/sim/test_runs.py::test_cocotb_closed_loop_both_transports[icarus]",       # 32 s
    "tests/hdl/test_formal.py::test_property_holds[core_writeback]",                 # 31 s
    "tests/hdl/test_core_rtl.py::test_outputs_do_not_depend_on_tick_divider",        # 30 s
    "tests/sim/experiments/test_robustness.py::test_robustness_map",                 # 30 s
    "tests/sim/experiments/test_runner.py::test_dask_cluster",                       # 27 s
    "tests/hdl/test_board.py::test_whole_board_closed_loop[icarus]",                 # 27 s
    "tests/hdl/test_core_formal.py::test_inputs_first_operations",                   # 26 s
    "tests/hdl/test_formal.py::test_property_holds[core_cover_datapath]",            # 24 s
    # issue 25's, timed with the machine's load average near 20 (halve them, roughly, for a
    # machine of its own)
    "tests/hdl/test_formal.py::test_lockup_property_catches",                        # 68 s
    "tests/hdl/test_formal.py::test_property_holds[core_timing_one_channel]",        # 55 s
    "tests/hdl/test_core_formal.py::test_idle_property_catches",                     # 35-39 s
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
