"""The simulated board on a serial port (``python -m sim.board_sim``) driven by the host tool's
command line through a real pyserial port, as on the DE0-Nano.

The board simulation and the host tool run as subprocesses; the link runs at 3.125 MBd and the
logger holds 512 entries (both options of both programs) so that one maneuver with its log
readout is ~50 ms of board time. The host tool's timeouts get the ``--slack`` the simulation
announces. The in-process tests (:class:`sim.board_sim.BoardLink`) check the three-channel
board with the ADC128S022 the same way, without a port.
"""

import csv
import gc
import json
import os
import pathlib
import random
import re
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import pywellen
import serial
from amaranth.hdl import UnusedElaboratable

from boards.host import protocol, tool
from boards.host.tool import Board, run_experiment
from gen import design_file
from gen.board import BoardConfig
from gen.config import preset
from gen.design import derive
from gen.design_file import CoreOptions
from hdl.core import GAIN_NAMES
from hdl.io.link_format import Fault, Flag, Result
from hdl.io.logger import LogLayout, log_layout
from sim import board_sim
from sim.board_sim import BoardLink, BoardSimulation, find_start, replay_log, restart_matches
from sim.plant import PlantConfig
from sim.rtl.cache import REPO

BAUD = 3_125_000
LOG_DEPTH = 512
COMMON = ["--baud", str(BAUD), "--log-depth", str(LOG_DEPTH)]
#: The board the simulation runs: the host tool learns its log from IDENT, the baud it is told.
BOARD = BoardConfig(sensor="ext_adc", baud=BAUD, log_depth=LOG_DEPTH)
BUILD = REPO / "build" / "tests" / "board_sim"
#: Wall time allowed for a board simulation to start: the first run builds the harness.
START_TIMEOUT_S = 900


class BoardSimProcess:
    """``python -m sim.board_sim`` in a subprocess; its stdout collected by a thread."""

    def __init__(self, *args):
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sim.board_sim", *COMMON, "--build", str(BUILD), *args],
            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.lines = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        rtf = self.wait_for(r"real-time factor ([0-9.]+): run the host tool with --slack (\d+)",
                            START_TIMEOUT_S)
        self.rtf, self.slack = float(rtf.group(1)), int(rtf.group(2))

    def _read(self):
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def wait_for(self, pattern, timeout_s):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for line in list(self.lines):
                hit = re.search(pattern, line)
                if hit:
                    return hit
            if self.proc.poll() is not None and not self._reader.is_alive():
                break
            time.sleep(0.05)
        raise AssertionError(f"no line matching {pattern!r}; output:\n" + "\n".join(self.lines))

    def endpoint(self, kind):
        return self.wait_for(rf"board-sim: {kind} (\S+)", 1).group(1)

    def children(self):
        """Processes whose parent is the board simulation."""
        out = []
        for stat in pathlib.Path("/proc").glob("[0-9]*/stat"):
            try:
                fields = stat.read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == self.proc.pid:
                out.append(int(stat.parent.name))
        return out

    def interrupt(self, timeout_s=30):
        """Ctrl-C; returns the exit code."""
        self.proc.send_signal(signal.SIGINT)
        code = self.proc.wait(timeout_s)
        self._close()
        return code

    def kill(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self._close()

    def _close(self):
        # The process has exited: its end of the pipe is closed, so the reader sees EOF.
        self._reader.join()
        self.proc.stdout.close()


def host_tool(port, slack, *args):
    """The host tool's command line against ``port``; returns its stdout (fails on an error)."""
    res = subprocess.run([sys.executable, "-m", "boards.host.tool", "--port", port,
                          "--slack", str(slack), "--baud", str(BAUD), *args],
                         cwd=REPO, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout + res.stderr
    return res.stdout


def parse_status(text):
    return {key: int(value) for key, value in re.findall(r"^\s*(\w+): (\d+)$", text, re.M)}


def read_log_csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def replay(cfg, layout, words, first, entries, targets):
    """The log the IntModel predicts for the board's sensor words (``first``: the conversion
    the core's first tick read), aligned on the logged y; returns ``(entries, start tick)``."""
    core = words[first:]
    start = find_start(layout, core, entries)
    core = core[:start + len(entries)]
    return replay_log(cfg, layout, core, start=start, targets=targets), start


@pytest.fixture(scope="module")
def shared_sim():
    """One board simulation (a pty and a loopback socket) for the tests that do not stop it."""
    sim = BoardSimProcess("--seed", "5", "--port-kind", "both")
    yield sim
    sim.kill()


def test_experiment_through_the_pty_is_bit_exact_and_ctrl_c_ends_cleanly(tmp_path):
    cfg = preset("experiment", channels=1)
    layout = log_layout(derive(cfg), depth=LOG_DEPTH)
    record = tmp_path / "record.npz"
    sim = BoardSimProcess("--seed", "3", "--record", str(record))
    try:
        pts = sim.endpoint("pty")
        assert re.fullmatch(r"/dev/pts/\d+", pts)
        idle = parse_status(host_tool(pts, sim.slack, "--status"))
        target = idle["sensor_0"] + 3000       # 0.55 mm at 5.46 counts/um
        out = host_tool(pts, sim.slack, "--target", str(target), "--out", str(tmp_path))
        assert (tmp_path / "log.csv").exists() and (tmp_path / "log.png").exists(), out
        full = parse_status(host_tool(pts, sim.slack, "--status"))
        children = sim.children()
        code = sim.interrupt()
    finally:
        sim.kill()
    assert code == 0, "\n".join(sim.lines)
    assert children == []
    assert not os.path.exists(pts), "the pseudo terminal outlived the board simulation"
    assert any("stopped after" in line for line in sim.lines)

    # Status and faults: a complete record, no fault, no link error, the maneuver over.
    assert full["faults"] == 0 and idle["faults"] == 0
    assert full["flags"] & Flag.LOG_FULL and not full["flags"] & Flag.MOVING
    assert full["log_count"] == LOG_DEPTH
    for name in ("crc_errors", "length_errors", "unknown_commands", "timeouts",
                 "garbage_bytes", "overruns"):
        assert full[name] == 0, name
    # SET_TARGETS, START, the polls and the log blocks since the idle status, all answered.
    assert full["frames_ok"] - idle["frames_ok"] >= 2 + layout.blocks + 1

    # The log equals the IntModel fed the samples the board's core read.
    entries = [{k: float(v) for k, v in row.items()} for row in read_log_csv(tmp_path / "log.csv")]
    assert len(entries) == LOG_DEPTH
    with np.load(record) as rec:
        words = rec["adc_words"].tolist()
    first = json.loads(record.with_suffix(".json").read_text())["first_core_conversion"]
    assert first == 1          # the plant at rest is in range from conversion 0 on
    expected, start = replay(cfg, layout, words, first, entries, [target])
    got = [{name: e[name] for name in layout.names} for e in entries]
    assert got == expected
    assert start > 0
    assert max(abs(e["u"]) for e in entries) > 1.0        # the coil was driven
    assert abs(entries[-1]["y"] - target) < 30 * cfg.sensor_gain_counts_per_um


def test_garbage_client_then_the_next_client_gets_correct_answers(shared_sim):
    pts = shared_sim.endpoint("pty")
    before = parse_status(host_tool(pts, shared_sim.slack, "--status"))
    rng = random.Random(11)
    garbage = bytes(rng.randrange(256) for _ in range(300))
    garbage += protocol.set_targets(40000, 0, 0)[:5]            # ends inside a frame
    client = serial.serial_for_url(pts, baudrate=BAUD)
    client.write(garbage)
    client.flush()
    # Stay until the board has taken the bytes (300 bytes: ~1 ms of board time), then leave.
    time.sleep(min(30.0, 2e-3 * shared_sim.slack + 0.5))
    client.close()
    time.sleep(0.5)
    after = parse_status(host_tool(pts, shared_sim.slack, "--status"))
    decoder = protocol.FrameDecoder()
    decoder.feed(garbage)
    decoder.timeout()                # the line went quiet inside the last frame
    expected = decoder.counters
    assert expected["timeouts"] == 1 and expected["garbage_bytes"] > 0
    for name, count in expected.items():
        if name != "frames_ok":
            assert after[name] - before[name] == count, name
    # The garbage acted on nothing: no maneuver, no record, no fault.
    assert after["faults"] == 0 and after["flags"] == before["flags"] == 0
    assert any("client gone" in line for line in shared_sim.lines)


def test_trials_write_one_log_per_target(shared_sim, tmp_path):
    pts = shared_sim.endpoint("pty")
    host_tool(pts, shared_sim.slack, "--trials", "2", "--seed", "5", "--out", str(tmp_path))
    rows = read_log_csv(tmp_path / "trials.csv")
    assert [r["trial"] for r in rows] == ["0", "1"]
    for r in rows:
        log = tmp_path / r["log"]
        assert (log / "log.png").exists()
        entries = read_log_csv(log / "log.csv")
        assert len(entries) == LOG_DEPTH
        assert float(entries[0]["y"]) == float(r["first_y"])
        assert r["faults"] == "0"
    assert rows[0]["target_0"] != rows[1]["target_0"]


def host_tool_fails(port, slack, *args):
    """The host tool's command line that must fail: ``(exit code, stderr)``."""
    res = subprocess.run([sys.executable, "-m", "boards.host.tool", "--port", port,
                          "--slack", str(slack), "--baud", str(BAUD), *args],
                         cwd=REPO, capture_output=True, text=True, timeout=600)
    assert res.returncode != 0, res.stdout
    return res.returncode, res.stderr


def test_the_board_identifies_itself_and_a_board_of_another_design_is_refused(shared_sim,
                                                                              tmp_path):
    """IDENT: the board's design hash is the design file's (a file of the board's design is
    accepted); another design (the preset's, with the 2047-entry log at 115200 baud) is
    refused in one line, exit 1, naming both hashes and the differing fields."""
    pts = shared_sim.endpoint("pty")
    mine = tmp_path / "sim_board.toml"
    mine.write_text(f"[board]\nbaud = {BAUD}\nlog_depth = {LOG_DEPTH}\n")
    design = design_file.load(mine)
    out = host_tool(pts, shared_sim.slack, "--ident")
    assert re.search(rf"design hash: {design.hash}$", out, re.M), out
    assert re.search(rf"log: channel 0, {LOG_DEPTH} entries: y SQ18.0, z2 SQ", out, re.M), out
    assert "frames_ok" in host_tool(pts, shared_sim.slack, "--design", str(mine), "--status")
    code, err = host_tool_fails(pts, shared_sim.slack, "--preset", "experiment", "--status")
    other = design_file.preset("experiment").hash
    assert code == 1
    assert err.strip() == (f"error: the board runs design {design.hash}, not {other} of "
                           f"preset experiment: design_hash, log_depth differ")
    # a fixed-gain board refuses --load-gains in one line
    code, err = host_tool_fails(pts, shared_sim.slack, "--design", str(mine), "--load-gains",
                                "wc=500")
    assert code == 1 and err.strip() == (
        "error: the board was built without run-time gains ([core] runtime_gains = false): "
        "LOAD_GAINS refused")


def test_socket_on_another_interface_warns_and_serves(tmp_path):
    sim = BoardSimProcess("--port-kind", "socket", "--bind", "0.0.0.0")
    try:
        url = sim.endpoint("socket")
        port = url.rsplit(":", 1)[1]
        status = parse_status(host_tool(f"socket://localhost:{port}", sim.slack, "--status"))
        code = sim.interrupt()
    finally:
        sim.kill()
    assert code == 0
    assert status["faults"] == 0 and status["frames_ok"] >= 1
    warnings = [line for line in sim.lines if "WARNING" in line]
    assert len(warnings) == 1 and "0.0.0.0" in warnings[0] and "authentication" in warnings[0]


def test_loopback_socket_serves_without_a_warning(shared_sim):
    url = shared_sim.endpoint("socket")
    assert re.fullmatch(r"socket://localhost:\d+", url)
    status = parse_status(host_tool(url, shared_sim.slack, "--status"))
    assert status["faults"] == 0 and status["frames_ok"] >= 1
    assert not any("WARNING" in line for line in shared_sim.lines)


def test_three_channels_onboard_adc_in_process():
    """The manipulator on the ADC128S022 (a scan of 3 + 1 frames per period): the host tool's
    experiment over :class:`BoardLink` matches the IntModel, and every channel reaches its
    target's neighbourhood (the core did start: it once waited for all channels at once)."""
    cfg = preset("experiment", channels=3)
    depth = 300
    plant = PlantConfig.for_controller(cfg, model="manipulator", seed=2)
    sim = BoardSimulation(cfg, BoardConfig(sensor="onboard", baud=BAUD, log_depth=depth), plant,
                          BUILD, record=True)
    try:
        board = Board(BoardLink(sim), baud=BAUD)
        layout = log_layout(derive(cfg), depth=depth)
        board.link.sleep(0.002)
        idle = board.status()
        start_true = sim.plant.true_counts.copy()
        targets = [idle["sensor_0"] + 3000, 32768 - 2000, 32768 - 4000]
        entries, status = run_experiment(board, layout, targets)
        rec = sim.records()
        first = sim.first_core_conversion()
    finally:
        sim.close()
    assert status["faults"] == 0 and status["log_count"] == depth
    expected, _ = replay(cfg, layout, rec["adc_words"].tolist(), first, entries, targets)
    assert [{n: e[n] for n in layout.names} for e in entries] == expected
    # The ADC128S022's 12 bits: every word the core read is a scaled 12-bit value.
    words = rec["adc_words"]
    assert np.array_equal(words, ((words >> 4) << 4) | (words >> 12))
    # Each leg went at least 90 % of the way in the 14 ms the log covers.
    remaining = np.abs(rec["true_counts"][-1] - targets)
    assert np.all(remaining < 0.1 * np.abs(np.array(targets) - start_true)), remaining


def test_sensor_hook_rail_reading_latches_a_fault_and_0_v(monkeypatch):
    """The fault-injection hook: a sensor stuck at 0 counts (a rail) latches SENSOR_RANGE, and
    the bridge puts exactly 0 V mean on the coil (equal on-times of both diagonals) from the
    period after the fault on, until the host clears it."""
    cfg = preset("experiment", channels=1)
    plant = PlantConfig.for_controller(cfg, model="single", seed=4)
    sim = BoardSimulation(cfg, BOARD, plant, BUILD, record=True)
    try:
        board = Board(BoardLink(sim), baud=BAUD)
        board.link.sleep(0.002)
        assert board.status()["faults"] == 0
        sim.sensor_hook = lambda period, counts: [0] * len(counts)
        fault_period = sim.periods
        board.link.sleep(0.001)
        faulted = board.status()
        sim.sensor_hook = None
        board.link.sleep(0.001)
        latched = board.status()
        rec = sim.records()
    finally:
        sim.close()
    # The design behind a cached build is never elaborated: collecting it must not warn
    # ("created but never used", an error under pytest's filterwarnings). Amaranth keeps that
    # warning silent until something has been elaborated in the process: unsilence it here.
    monkeypatch.setattr(UnusedElaboratable, "_MustUse__silence", False)
    del sim, board
    gc.collect()
    assert faulted["faults"] & Fault.SENSOR_RANGE and latched["faults"] == faulted["faults"]
    assert faulted["sensor_0"] == 0
    assert np.all(rec["adc_words"][fault_period + 1:fault_period + 5] == 0)
    # The core's u may have been nonzero before; after the watchdog, 0 V in every window.
    assert np.all(rec["volts"][fault_period + 3:] == 0.0), rec["volts"][fault_period:][:8]


def test_fst_window_from_the_first_start(tmp_path):
    """``--fst-on-start N``: the dump covers the N control periods after the START request,
    i.e. exactly N core ticks (``done`` pulses), and gets its ``.gtkw``."""
    fst = tmp_path / "start.fst"
    sim = BoardSimProcess("--fst", str(fst), "--fst-on-start", "20")
    try:
        client = serial.serial_for_url(sim.endpoint("pty"), baudrate=BAUD)
        client.write(protocol.set_targets(33000, 0, 0) + protocol.start())
        client.flush()
        sim.wait_for(r"board-sim: wrote .*start\.fst and .*start\.gtkw", 120)
        client.close()
        code = sim.interrupt()
    finally:
        sim.kill()
    assert code == 0
    # The tick-strobed core says ``done`` once per computed tick (it has no ``valid``).
    done = next(v for v in pywellen.Waveform(str(fst)).all_vars()
                if v.full_name.endswith(".core.done"))
    assert sum(value == 1 for _, value in done.tv) == 20


@pytest.mark.parametrize("argv, message", [
    (["--baud", "20e6"], r"baud 20000000.0 needs a divider of 2 .* allowed baud <= "),
    (["--fst", "x.fst", "--fst-periods", "5:3"], r"allowed FIRST:LAST with 0 <= FIRST < LAST"),
    (["--fst", "x.fst"], r"exactly one of --fst-periods FIRST:LAST or --fst-on-start N"),
    (["--fst-on-start", "4"], r"need --fst PATH"),
    (["--coulomb-n", "-1"], r"coulomb_n = -1.0 is out of range"),
    (["--moving-mass-g", "0"], r"--moving-mass-g: moving_mass_g = 0.0 is out of range: "
                               r"allowed 0.0 < moving_mass_g"),
    (["--channels", "1", "--payload-g", "50"],
     r"applies to the models \('manipulator', 'manipulator_reduced'\) only"),
])
def test_bad_options_are_refused_before_any_build(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        board_sim.main(argv)
    assert exc.value.code == 2
    assert re.search(message, capsys.readouterr().err)


@pytest.mark.slow
def test_load_gains_over_the_uart_is_bit_exact_from_the_next_tick_and_survives_a_fault(
        monkeypatch):
    """Run-time gains end to end: LOAD_GAINS over the simulated UART, in the middle of a logged
    maneuver of the closed loop, changes the response exactly as ``IntModel.load_gain``
    predicts from the next tick on (every logged value of every tick; the same load one tick
    earlier or later, or none, does not match); after a watchdog fault and the host's clear
    the restarted core still runs with the loaded gain (the board's shadow replay)."""
    cfg = preset("experiment", channels=1)
    plant = PlantConfig.for_controller(cfg, model="single", seed=6)
    sim = BoardSimulation(cfg, BOARD, plant, BUILD, record=True,
                          core=CoreOptions(runtime_gains=True))
    name = "kp_t"
    index = GAIN_NAMES.index(name)
    raw = getattr(sim.board.design.coefs, name).raw // 2
    try:
        board = Board(BoardLink(sim), baud=BAUD)
        layout = log_layout(sim.board.design, depth=LOG_DEPTH)
        board.link.sleep(0.002)
        target = board.status()["sensor_0"] + 3000
        assert board.set_targets([target]) == Result.OK
        assert board.start() == Result.OK
        board.link.sleep(100 * cfg.period_s)
        # The frame goes out from the start of period `sent`; the gain write lands after the
        # frame's last bit, inside that period and after its tick, so the first tick with the
        # new gain is the next period's, which reads conversion sent + 1.
        sent = sim.periods
        frame_cycles = len(protocol.load_gains(index, raw)) * 10 * sim.board.uart_divider
        assert sim.board.conversion_cycles + 2 < frame_cycles < sim.board.tick_divider - 50
        assert board.load_gain(index, raw) == Result.OK
        board.link.sleep(LOG_DEPTH * cfg.period_s)
        entries = board.read_log(layout)
        words = sim.records()["adc_words"].tolist()
        first = sim.first_core_conversion()

        # A fault, the clear, a maneuver on the restarted core.
        sim.sensor_hook = lambda period, counts: [0] * len(counts)
        board.link.sleep(0.001)
        sim.sensor_hook = None
        clear_at = sim.periods
        assert board.clear_faults() == Result.OK
        board.link.sleep(0.002)
        assert board.status()["faults"] == 0
        back = board.status()["sensor_0"] - 2000
        assert board.set_targets([back]) == Result.OK
        assert board.start() == Result.OK
        board.link.sleep(LOG_DEPTH * cfg.period_s + 0.001)
        after = board.read_log(layout)
        words_after = sim.records()["adc_words"].tolist()
    finally:
        sim.close()
    monkeypatch.setattr(UnusedElaboratable, "_MustUse__silence", False)
    del sim, board
    gc.collect()

    core = words[first:]
    start = find_start(layout, core, entries)
    core = core[:start + len(entries)]
    load_tick = sent + 1 - first
    assert start < load_tick < start + len(entries)
    got = [{n: e[n] for n in layout.names} for e in entries]

    def predicted(tick):
        loads = [] if tick is None else [(tick, name, raw)]
        return replay_log(cfg, layout, core, start=start, targets=[target], gain_loads=loads)

    assert got == predicted(load_tick)
    for other in (load_tick - 1, load_tick + 1, None):
        assert got != predicted(other), other
    # The restarted core: the IntModel reset on the restart's samples, with the loaded gain.
    matches = restart_matches(cfg, layout, words_after, clear_at, after, back,
                              gain_loads=[(0, name, raw)])
    assert matches == [2], matches
    assert restart_matches(cfg, layout, words_after, clear_at, after, back) == []


@pytest.mark.slow
def test_host_load_gains_of_a_new_tuning_changes_the_log_from_the_next_tick(monkeypatch):
    """The host tool's ``--load-gains wc=... wo=...`` (:func:`boards.host.tool.load_gains`,
    what the command line calls) in the middle of a logged maneuver: each LOAD_GAINS applies
    from the tick after its frame, so the log equals the IntModel loaded with the new tuning's
    gain words at those ticks (and not the log without the loads)."""
    cfg = preset("experiment", channels=1)
    plant = PlantConfig.for_controller(cfg, model="single", seed=6)
    sim = BoardSimulation(cfg, BOARD, plant, BUILD, record=True,
                          core=CoreOptions(runtime_gains=True))
    new = tool.parse_gain_spec(["wc=480", "wo=1600"], cfg)
    sent = []
    try:
        board = Board(BoardLink(sim), baud=BAUD)
        ident = board.ident()
        layout = LogLayout.from_ident(ident)
        plain_load = board.load_gain

        def timed_load(index, raw, sim=sim):     # the period each frame goes out in
            sent.append((sim.periods, GAIN_NAMES[index], raw))
            return plain_load(index, raw)
        board.load_gain = timed_load
        board.link.sleep(0.002)
        target = board.status()["sensor_0"] + 3000
        assert board.set_targets([target]) == Result.OK
        assert board.start() == Result.OK
        board.link.sleep(100 * cfg.period_s)
        words = tool.load_gains(board, ident, cfg, new)
        board.link.sleep(LOG_DEPTH * cfg.period_s)
        entries = board.read_log(layout)
        rec = sim.records()["adc_words"].tolist()
        first = sim.first_core_conversion()
    finally:
        sim.close()
    monkeypatch.setattr(UnusedElaboratable, "_MustUse__silence", False)
    del sim, board
    gc.collect()
    assert [(n, r) for _, n, r in sent] == words and len(words) == len(GAIN_NAMES)
    core = rec[first:]
    start = find_start(layout, core, entries)
    core = core[:start + len(entries)]
    loads = [(period + 1 - first, name, raw) for period, name, raw in sent]
    got = [{n: e[n] for n in layout.names} for e in entries]
    assert got == replay_log(cfg, layout, core, start=start, targets=[target], gain_loads=loads)
    assert got != replay_log(cfg, layout, core, start=start, targets=[target])
