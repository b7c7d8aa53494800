"""The fault table's short version (``make faults`` runs every fault): a sensor fault and an open
coil on the board simulation in closed loop, judged on what the issue asks of every detected
fault."""

import gc

import pytest
from amaranth.hdl import UnusedElaboratable

from gen.config import preset
from hdl.board import default_disturbance_limit_volts
from hdl.io.link_format import Fault
from sim import faults
from sim.rtl.cache import REPO

BUILD = REPO / "build" / "tests" / "board_sim"


def test_out_of_range_is_latched_at_0_v_refused_cleared_and_restarts_bumplessly(
        monkeypatch, tmp_path):
    row, rec = faults.run_case(faults.FAULTS["out_of_range"], BUILD, seed=3)
    monkeypatch.setattr(UnusedElaboratable, "_MustUse__silence", False)
    gc.collect()
    assert row["detected"]
    assert row["fault_flags"] == Fault.SENSOR_RANGE | (1 << 8)
    # Latched in the period of the bad sample; the bridge at 0 V from there to the clear.
    assert row["detect_periods"] == 0
    assert row["zero_v_after_detect_periods"] <= 1
    p = row["periods"]
    assert (rec["bridge_volts"][p["fault"] + 1:p["clear"], 0] == 0).all()
    # The host: the fault in its first poll after the bad sample, START refused, the flags
    # still latched after the sensor recovered, gone after CLEAR_FAULTS; no link error.
    assert row["host_seen_ms"] is not None and row["host_seen_ms"] < 2 * faults.POLL_S * 1e3
    assert row["start_during_fault"] == "FAULT"
    assert row["status_latched"]["faults"] == row["fault_flags"]
    assert row["status_cleared"]["faults"] == 0
    assert row["link_errors"] == 0
    # Recovery: the IntModel reset on the restart's samples (first tick two conversions after
    # the clear's period, see sim.board_sim.restart_matches) predicts the next maneuver's log.
    assert row["recovery_restart_offsets"] == [2]
    assert row["recovery_step_v"] <= row["new_target_step_v"]
    assert (abs(rec["bridge_volts"][p["clear"] + 10:, 0]) > 0).any()   # it drives again
    row["deviation_um"] = 0.0
    text = faults.write_report([row], tmp_path).read_text()
    assert row["description"] in text


@pytest.mark.slow
def test_open_coil_is_caught_by_the_disturbance_limit_and_restarts_bit_exact(monkeypatch):
    """The board senses no coil current: an open coil shows only as the observer's z3 running
    to ``-b u`` once the loop tries to move, and the disturbance limit latches it (flag and
    channel bit, 0 V in the same period); the restart after the clear is the IntModel's."""
    row, rec = faults.run_case(faults.FAULTS["coil_open"], BUILD, seed=3)
    monkeypatch.setattr(UnusedElaboratable, "_MustUse__silence", False)
    gc.collect()
    assert row["fault_flags"] == Fault.DISTURBANCE | (1 << 8)
    assert row["start_during_fault"] == "OK" and row["detect_after_start_ms"] > 0
    assert row["zero_v_after_detect_periods"] <= 1
    limit_v = default_disturbance_limit_volts(preset("experiment"))
    assert row["max_z3_volts"] >= limit_v
    assert row["recovery_restart_offsets"] == [2]
    assert row["recovery_step_v"] <= row["new_target_step_v"]
