"""The simulated board on a serial port: the board design on Verilator, the MuJoCo plant on its
pins, its UART on a pseudo terminal or a TCP socket (``make board-sim``).

``python -m sim.board_sim`` runs :class:`hdl.board.BoardTop` (the design ``make bitstream``
wraps in the DE0-Nano's I/O buffers) in the native harness of :mod:`sim.rtl.board_harness`: the
ADC's SPI pins are fed by the plant (the single voice coil for one channel, the manipulator for
three), the PWM outputs are averaged over each control period into the coil voltages, and the
UART pins are bridged, at the real bit time, to a serial endpoint that a stock client opens:

* ``--port-kind pty`` (default): a pseudo terminal; its ``/dev/pts/N`` is printed at start;
* ``--port-kind socket``: a TCP listener for pyserial's ``socket://HOST:PORT`` URL, on loopback
  unless ``--bind`` names another interface (then it warns: the link has no authentication);
* ``--port-kind both``.

The host tool then runs the experiment exactly as on the board, with the ``--slack K`` the
simulation prints::

    python -m boards.host.tool --port /dev/pts/N --target 38228 --slack K

It runs until stopped: Ctrl-C (SIGINT) or SIGTERM end it with exit code 0. A client may come and
go: while none is connected, the board's replies are dropped (as on an unplugged cable), and
bytes a client sent before it left still reach the board. The simulation is slower than real
time; it measures its real-time factor (RTF: board seconds per wall second) and prints it with
the ``--slack`` the host tool needs (its wall-clock timeouts multiplied by about 2 / RTF).

Time mapping: control period k of the board (between the chip-select edges that start
conversions k and k + 1) is plant tick k. Conversion k delivers the plant's reading after k
ticks (conversion 0 the plant at rest); the plant holds, over tick k, the mean voltage the
bridge put on the coil in that window. ``--record`` saves what the core read per conversion,
the coil voltages and the true positions (``.npz``), so a run can be replayed through the
:class:`gen.model.IntModel`; :class:`BoardLink` drives a :class:`BoardSimulation` from Python
without a port (board-time timeouts), and its ``sensor_hook``/``coil_hook`` inject faults.
"""

from __future__ import annotations

import errno
import ipaddress
import json
import math
import os
import pathlib
import signal
import socket
import sys
import time
import tty

import numpy as np

from boards.host import Link, protocol
from gen import cli, design_file
from gen.board import LOG_VARIABLES
from gen.design import derive
from gen.model import IntModel
from hdl._validating import check_only
from hdl.board import BoardTop
from hdl.io import Command
from sim.plant import Plant, PlantConfig, add_plant_arguments, apply_plant_options, plant_options
from sim.rtl import REPO, VerilatorBoard, build_board_harness, wave_groups, write_gtkw

__all__ = ["BoardSimulation", "BoardLink", "replay_log", "find_start", "restart_matches",
           "PtyEndpoint", "SocketEndpoint", "suggested_slack", "build_parser", "main"]

#: Wall seconds between the progress lines (board time, RTF, bytes moved).
REPORT_EVERY_S = 5.0
#: Periods between accept() polls of a socket listener (a system call each).
ACCEPT_EVERY_PERIODS = 64


def suggested_slack(rtf):
    """Timeout multiplier for the host tool at real-time factor ``rtf`` (a factor 2 of margin
    for a loaded machine), at least 1."""
    return max(1, math.ceil(2.0 / max(rtf, 1e-6)))


class BoardSimulation:
    """The board harness with the plant on its pins, one control period per :meth:`step`.

    Parameters
    ----------
    cfg : AdrcConfig
    board : BoardConfig
        The board around the core (:class:`gen.board.BoardConfig`).
    plant_cfg : PlantConfig
        It must agree with ``cfg`` (:meth:`PlantConfig.check_controller`; make it with
        :meth:`PlantConfig.for_controller`).
    build_root : path
        Harness build cache.
    trace : bool
        Use the FST-capable build (:meth:`trace`).
    record : bool
        Keep per-conversion records (:meth:`records`).
    core : CoreOptions or None
        How the core is built (:class:`gen.design_file.CoreOptions`; default the defaults).

    Members
    -------
    board : BoardTop
    hw : VerilatorBoard
    plant : Plant
    periods : int
        Control periods completed since reset.
    sensor_hook : callable or None
        ``hook(period, counts) -> counts``: what the ADC converts instead of the plant's
        reading (fault injection: stuck-at, dropout to a rail, bursts); ``None``: the plant.
    coil_hook : callable or None
        ``hook(period, volts) -> volts``: what the plant gets instead of the bridge's mean
        voltages (an open coil, a supply sag); ``None``: the bridge's.
    """

    def __init__(self, cfg, board, plant_cfg, build_root, *, trace=False, record=False,
                 log=print, core=None):
        plant_cfg.check_controller(cfg)
        if plant_cfg.n_channels != cfg.channels:
            raise ValueError(f"the plant model {plant_cfg.model!r} has {plant_cfg.n_channels} "
                             f"channels; cfg.channels is {cfg.channels}")
        self.cfg = cfg
        self.board = BoardTop(cfg, board, core)
        lib = build_board_harness(self.board, build_root, trace=trace, log=log)
        self.hw = VerilatorBoard(lib, self.board)
        self.plant = Plant(plant_cfg)
        self.periods = 0
        self.sensor_hook = None
        self.coil_hook = None
        self._record = record
        self._words, self._volts, self._true = [], [], []
        self._bridge, self._leds, self._current = [], [], []
        # The window from reset to conversion 0; conversion 0 reads the plant at rest.
        self.hw.run_period()
        self._convert(self.plant.reset())

    def _convert(self, counts):
        counts = [int(c) for c in counts]
        if self.sensor_hook is not None:
            counts = [int(c) for c in self.sensor_hook(self.periods, counts)]
        self.hw.set_adc(counts)
        if self._record:
            self._words.append(self.hw.adc_words(counts))
            self._true.append(self.plant.true_counts.tolist())

    def step(self):
        """One control period: clock the board to the next conversion, step the plant with the
        window's mean coil voltages, set the ADC to the new reading. Returns the bytes the
        board sent meanwhile."""
        cycles, on_a, on_b = self.hw.run_period()
        supply = self.cfg.supply_volts
        bridge = [supply * (a - b) / cycles for a, b in zip(on_a, on_b)]
        volts = bridge if self.coil_hook is None else list(self.coil_hook(self.periods, bridge))
        if self._record:
            self._bridge.append(bridge)
            self._volts.append(volts)
            self._leds.append(self.hw.leds)
        self._convert(self.plant.step(volts))
        if self._record:
            self._current.append(self.plant.coil_current_a.tolist())
        self.periods += 1
        return self.hw.receive()

    def send(self, data):
        """Bytes onto the board's ``uart_rx`` line (queued, sent at the bit time)."""
        self.hw.send(data)

    @property
    def board_time_s(self):
        return self.periods * self.cfg.period_s

    def first_core_conversion(self):
        """Index (into :meth:`records`' ``adc_words``) of the conversion the core's first tick
        reads.

        The board holds the core in reset until a conversion of every channel is inside the
        watchdog's range, and releases it so that its first tick falls right after the next
        conversion (:mod:`hdl.board`): that conversion is the core's first sensor sample.
        """
        wd = self.board.watchdog
        for k, row in enumerate(self._words):
            if all(wd.min_counts <= w <= wd.max_counts for w in row):
                return k + 1
        raise ValueError("no conversion has had every channel in range: the core has not "
                         "started")

    def records(self):
        """``{"adc_words": (conversions, channels), "volts": (periods, channels),
        "bridge_volts": (periods, channels), "leds": (periods,), "coil_current_a": (periods,
        channels), "true_counts": (conversions, channels)}`` as arrays (``record=True``).

        Window ``k`` (``volts[k]``, ``leds[k]`` at its end) follows conversion ``k``;
        ``bridge_volts`` is the bridge's mean voltage, ``volts`` what the plant got (they differ
        only under a ``coil_hook``)."""
        return {"adc_words": np.array(self._words, dtype=np.int64),
                "volts": np.array(self._volts, dtype=float),
                "bridge_volts": np.array(self._bridge, dtype=float),
                "leds": np.array(self._leds, dtype=np.int64),
                "coil_current_a": np.array(self._current, dtype=float),
                "true_counts": np.array(self._true, dtype=float)}

    def close(self):
        self.hw.close()


def replay_log(cfg, layout, words, *, start, targets, gain_loads=(), design=None):
    """The log entries the :class:`gen.model.IntModel` predicts for the samples a core read.

    Parameters
    ----------
    cfg : AdrcConfig
    layout : LogLayout
        The board's logger layout (channel, fields, stored formats).
    words : sequence of sequences of int
        The samples of the core's ticks from its first one (after a reset) on: one row per
        tick, one value per channel.
    start : int
        Tick (index into ``words``) that takes the START: the log's first entry.
    targets : sequence of int
    gain_loads : sequence of (tick, name, raw)
        Run-time gains: ``IntModel.load_gain(name, raw)`` before tick ``tick`` (the core's
        gain port applies a write at the next accepted tick).

    Returns
    -------
    list of dict
        One entry per tick from ``start`` to the end of ``words``, real values as the host
        decodes them (:meth:`LogLayout.decode`).
    """
    model = IntModel(cfg, derive(cfg) if design is None else design)
    loads = {}
    for tick, name, raw in gain_loads:
        loads.setdefault(tick, []).append((name, raw))
    expected = []
    for k, w in enumerate(words):
        for name, raw in loads.get(k, ()):
            model.load_gain(name, raw)
        if k == start:
            model.request_start(list(targets))
        out = model.tick(list(w))
        if k >= start:
            raw_values = {"y": w[layout.channel]}
            raw_values.update({name: out[name][layout.channel] for name in layout.names
                               if name != "y"})
            stored = layout.quantise(raw_values)
            expected.append({f.name: f.stored.to_real(stored[f.name]) for f in layout.fields})
    return expected


def find_start(layout, words, entries):
    """The tick (index into ``words``, one row per core tick) whose sample is the log's first
    y: the logged y sequence must occur exactly once in the samples (else ``ValueError``)."""
    ys = [int(e["y"]) for e in entries]
    ch = [int(w[layout.channel]) for w in words]
    hits = [k for k in range(len(ch) - len(ys) + 1) if ch[k:k + len(ys)] == ys]
    if len(hits) != 1:
        raise ValueError(f"the logged y occurs {len(hits)} times in the core's samples")
    return hits[0]


#: Conversions from the clear's period to the restarted core's first tick (see
#: :func:`restart_matches`).
RESTART_OFFSET = 2


def restart_matches(cfg, layout, words, clear_at, entries, target, gain_loads=()):
    """``[RESTART_OFFSET]`` if the post-recovery log equals the IntModel reset and started on
    conversion ``clear_at + RESTART_OFFSET``, else ``[]``.

    The board (:mod:`hdl.board`) restarts the core on the first good sample after the clear:
    with the CLEAR_FAULTS frame sent at the start of period ``clear_at`` it arrives after that
    period's sample, the next sample (``clear_at + 1``) releases the core and its first tick
    reads ``clear_at + 2``. That tick is pinned, not searched for: a restart a conversion
    early or late fails even where equal samples in a row would have matched there too.
    ``gain_loads``: as :func:`replay_log` (ticks from the restart)."""
    got = [{n: e[n] for n in layout.names} for e in entries]
    core = words[clear_at + RESTART_OFFSET:]
    try:
        start = find_start(layout, core, entries)
    except ValueError:
        return []
    core = core[:start + len(entries)]
    if replay_log(cfg, layout, core, start=start, targets=[target],
                  gain_loads=gain_loads) == got:
        return [RESTART_OFFSET]
    return []


class BoardLink(Link):
    """The host tool's :class:`~boards.host.tool.Link` straight into a :class:`BoardSimulation`
    in this process: timeouts and sleeps are board time (the simulation is stepped through
    them), so no slack is needed. For tests and scripted runs (fault injection) that drive the
    board from Python without a serial port."""

    def __init__(self, sim):
        self.sim = sim
        self._pending = bytearray()

    def write(self, data):
        self.sim.send(data)

    def read(self, timeout_s):
        periods = max(1, math.ceil(timeout_s / self.sim.cfg.period_s))
        for _ in range(periods):
            if self._pending:
                break
            self._pending += self.sim.step()
        data, self._pending = bytes(self._pending), bytearray()
        return data

    def sleep(self, seconds):
        for _ in range(math.ceil(seconds / self.sim.cfg.period_s)):
            self._pending += self.sim.step()


class PtyEndpoint:
    """A pseudo terminal: the simulation holds the master side, a client opens ``name``.

    The slave side is put in raw mode (no echo, no line editing: bytes pass unchanged) and
    closed again: reading the master then fails with EIO exactly while no client has it open,
    which is how a client's coming and going is seen.
    """

    kind = "pty"

    def __init__(self):
        self._master, slave = os.openpty()
        self.name = os.ttyname(slave)
        tty.setraw(slave)
        os.close(slave)
        os.set_blocking(self._master, False)
        self.connected = False
        self.dropped_bytes = 0

    @property
    def url(self):
        return self.name

    def read(self):
        """Bytes from the client (non-blocking; empty when none)."""
        try:
            data = os.read(self._master, 65536)
        except BlockingIOError:
            self.connected = True
            return b""
        except OSError as exc:
            if exc.errno != errno.EIO:
                raise
            self.connected = False
            return b""
        self.connected = True
        return data

    def write(self, data):
        if not self.connected:
            self.dropped_bytes += len(data)
            return
        try:
            sent = os.write(self._master, data)
        except (BlockingIOError, OSError):
            sent = 0
        self.dropped_bytes += len(data) - sent

    def close(self):
        os.close(self._master)


class SocketEndpoint:
    """A TCP listener for pyserial's ``socket://`` URL; one client at a time."""

    kind = "socket"

    def __init__(self, bind="127.0.0.1", port=0):
        self._listener = socket.create_server((bind, port))
        self._listener.setblocking(False)
        self.bind = bind
        self.port = self._listener.getsockname()[1]
        self._client = None
        self.dropped_bytes = 0

    @property
    def url(self):
        host = "localhost" if self.bind in ("127.0.0.1", "localhost") else self.bind
        return f"socket://{host}:{self.port}"

    @property
    def connected(self):
        return self._client is not None

    def poll_accept(self):
        """Take a waiting client if there is none; a second one is refused (closed)."""
        try:
            conn, _ = self._listener.accept()
        except BlockingIOError:
            return
        if self._client is not None:
            conn.close()
            return
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._client = conn

    def read(self):
        if self._client is None:
            return b""
        try:
            data = self._client.recv(65536)
        except BlockingIOError:
            return b""
        except OSError:
            data = b""
        if not data:                      # orderly close or reset: wait for the next client
            self._client.close()
            self._client = None
        return data

    def write(self, data):
        if self._client is None:
            self.dropped_bytes += len(data)
            return
        try:
            sent = self._client.send(data)
        except (BlockingIOError, OSError):
            sent = 0
        self.dropped_bytes += len(data) - sent

    def close(self):
        if self._client is not None:
            self._client.close()
        self._listener.close()


def _is_loopback(host):
    try:
        infos = socket.getaddrinfo(host, None)
    except socket.gaierror:
        return False
    return all(ipaddress.ip_address(info[4][0]).is_loopback for info in infos)


class _StartWatch:
    """Finds START requests in the bytes sent to the board (for ``--fst-on-start``)."""

    def __init__(self):
        self._decoder = protocol.FrameDecoder()

    def feed(self, data):
        return any(f.command == Command.START for f in self._decoder.feed(data))


def build_parser():
    ap = cli.Parser(prog="python -m sim.board_sim", description=__doc__.splitlines()[0])
    design_file.add_design_arguments(ap, default_preset="experiment")
    ap.add_argument("--channels", type=cli.choice(1, 3), default=None,
                    help="override the design's: 1 the single voice coil (Table V rig), 3 the "
                         "manipulator")
    ap.add_argument("--sensor", type=cli.choice("ext_adc", "onboard"), default=None,
                    help="the board's ADC (default: the design's; ext_adc for 1 channel, onboard "
                         "for 3)")
    # The plant options of make cosim and the experiments, with their validation; not the
    # input delay: here the coils see the board's PWM, whose timing is the board's own.
    add_plant_arguments(ap, exclude=("--input-delay-us",))
    ap.add_argument("--seed", type=cli.int_range(0, 2**63 - 1), default=None,
                    help="sensor noise seed (default: the design's [plant] seed)")
    ap.add_argument("--baud", type=cli.real_range(300, 25e6, note=(
        "the board's divider is checked against its clock as well")), default=None,
                    help="default: the design's")
    ap.add_argument("--log-variables", default=None, type=cli.list_of(
        cli.choice(*LOG_VARIABLES), max_items=len(LOG_VARIABLES)),
                    help="default: the design's")
    ap.add_argument("--log-bits", type=cli.int_range(8, 36, note="hdl.io.logger"), default=None,
                    help="default: the design's")
    ap.add_argument("--log-depth", type=cli.int_range(1, 16384, note="hdl.io.logger"),
                    default=None, help="default: the design's")
    ap.add_argument("--runtime-gains", action="store_true",
                    help="build the board with run-time gains (LOAD_GAINS)")
    ap.add_argument("--port-kind", type=cli.choice("pty", "socket", "both"), default="pty",
                    help="a pseudo-terminal, a TCP socket or both")
    ap.add_argument("--bind", default="127.0.0.1", type=cli.pattern(
        r"[\w.:\-\[\]]+", "a host name or IP address", "127.0.0.1", "localhost", "::1"),
                    help="socket: interface to listen on (default loopback only)")
    ap.add_argument("--port", type=cli.int_range(0, 65535), default=0,
                    help="socket: TCP port (0: any free one)")
    ap.add_argument("--record", default=None, type=cli.output_file(".npz"),
                    help="at exit, save per-conversion ADC words, coil voltages and true "
                         "positions to this .npz (and a .json summary beside it)")
    ap.add_argument("--fst", default=None, type=cli.output_file(".fst"),
                    help="write an FST of the board's internals")
    ap.add_argument("--fst-periods", default=None, metavar="FIRST:LAST",
                    type=cli.int_span(0, 10**9, note="about 13 hours of board time"),
                    help="FST window in control periods since reset")
    ap.add_argument("--fst-on-start", type=cli.int_range(1, 10**6, note=(
        "about 48 s of board time; a waveform of it takes gigabytes")), default=None,
                    metavar="N", help="FST of N periods from the first START request")
    ap.add_argument("--max-board-s", type=cli.real_range(0.0, 86400.0, low_open=True, note=(
        "a day of board time; without the option it runs until stopped")), default=None,
                    help="stop after this much board time (default: run until stopped)")
    ap.add_argument("--build", default=str(REPO / "build" / "board_sim"),
                    type=cli.output_dir(), help="harness build cache")
    ap.add_argument("--bench", type=cli.int_range(1, 10**7, note=(
        "a bound against a typo starting an hours-long run")), default=None,
                    metavar="PERIODS",
                    help="measure the speed over this many periods (no serial port) into "
                         "build/reports/board_sim_bench.md, then exit")
    return ap


def board_overrides(args):
    """The board programs' command-line overrides of the design
    (:func:`gen.design_file.resolve_design`'s ``overrides``): ``--channels``, ``--sensor``,
    ``--baud`` and the logger's options, those given."""
    return (("--channels", "controller", "channels", getattr(args, "channels", None)),
            ("--sensor", "board", "sensor", getattr(args, "sensor", None)),
            ("--baud", "board", "baud", getattr(args, "baud", None)),
            ("--log-variables", "board", "log_variables",
             None if getattr(args, "log_variables", None) is None
             else tuple(args.log_variables)),
            ("--log-bits", "board", "log_bits", getattr(args, "log_bits", None)),
            ("--log-depth", "board", "log_depth", getattr(args, "log_depth", None)),
            ("--runtime-gains", "core", "runtime_gains",
             True if getattr(args, "runtime_gains", False) else None))


def bench(sim, periods, out_dir):
    """Speed of the board simulation without a serial port: ``periods`` control periods of the
    board harness alone (ADC inputs fixed), then of the board with the plant. Writes
    ``board_sim_bench.json`` and ``.md`` to ``out_dir``; returns the result."""
    rows = {}
    hw, cycles_per_period = sim.hw, sim.board.tick_divider
    for name, fn in (("board harness alone (pins modelled in C++, no plant)", hw.run_period),
                     ("board + plant (one Plant.step per period)", sim.step)):
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(periods):
            fn()
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        rows[name] = {"wall_us_per_period": wall / periods * 1e6,
                      "cpu_us_per_period": cpu / periods * 1e6,
                      "cycles_per_s_wall": periods * cycles_per_period / wall,
                      "cycles_per_s_cpu": periods * cycles_per_period / cpu,
                      "rtf_wall": periods * sim.cfg.period_s / wall,
                      "rtf_cpu": periods * sim.cfg.period_s / cpu}
    load = os.getloadavg()
    result = {"periods": periods, "cycles_per_period": cycles_per_period,
              "board": sim.board.describe(), "load_average_1_5_15": list(load), "rows": rows}
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "board_sim_bench.json").write_text(json.dumps(result, indent=1, default=str))
    lines = ["# Board simulation speed", "",
             f"{periods} control periods of {cycles_per_period} cycles each, "
             f"{sim.cfg.channels} channel(s), sensor {sim.board.sensor}; machine load average "
             f"{load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f} at the end (2 cores, shared).", "",
             "| what | wall us/period | M cycles/s (wall) | RTF (wall) | RTF (CPU) |",
             "|---|---:|---:|---:|---:|"]
    for name, r in rows.items():
        lines.append(f"| {name} | {r['wall_us_per_period']:.0f} | "
                     f"{r['cycles_per_s_wall'] / 1e6:.2f} | {r['rtf_wall']:.3f} | "
                     f"{r['rtf_cpu']:.3f} |")
    (out / "board_sim_bench.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return result


class _Stop(Exception):
    """SIGTERM, handled like Ctrl-C."""


def _on_sigterm(signum, frame):
    raise _Stop()


def main(argv=None):
    return cli.run(build_parser(), _main, argv)


def _main(args):
    if args.fst is None and (args.fst_periods or args.fst_on_start):
        raise cli.UsageError("--fst-periods and --fst-on-start need --fst PATH")
    if args.fst is not None and (args.fst_periods is None) == (args.fst_on_start is None):
        raise cli.UsageError("--fst needs exactly one of --fst-periods FIRST:LAST or "
                             "--fst-on-start N")
    fst_window = args.fst_periods
    design = design_file.resolve_design(args, overrides=board_overrides(args))
    cfg = design.controller
    with cli.usage_errors(None):
        plant_fields = {} if args.seed is None else {"seed": args.seed}
        plant_cfg = apply_plant_options(PlantConfig.for_design(design, **plant_fields),
                                        plant_options(args))
        check_only(BoardTop, cfg, design.board, design.core)
    sim = BoardSimulation(cfg, design.board, plant_cfg, args.build,
                          trace=args.fst is not None, record=args.record is not None,
                          log=lambda *a: print(*a, file=sys.stderr, flush=True),
                          core=design.core)
    if args.bench is not None:
        try:
            bench(sim, args.bench, REPO / "build" / "reports")
        finally:
            sim.close()
        return 0

    endpoints = []
    if args.port_kind in ("pty", "both"):
        endpoints.append(PtyEndpoint())
    if args.port_kind in ("socket", "both"):
        if not _is_loopback(args.bind):
            print(f"board-sim: WARNING: listening on {args.bind}, not loopback: anyone who can "
                  f"reach this port can drive the simulated board (the link has no "
                  f"authentication)", flush=True)
        try:
            endpoints.append(SocketEndpoint(args.bind, args.port))
        except OSError as exc:
            sim.close()
            raise cli.UserError(f"--bind {args.bind} --port {args.port}: cannot listen there "
                                f"({exc}); choose another --port (0: any free one)") from exc
    sockets = [e for e in endpoints if e.kind == "socket"]
    info = sim.board.describe()
    for e in endpoints:
        print(f"board-sim: {e.kind} {e.url}", flush=True)
    board = sim.board.board
    print(f"board-sim: {design.source}, {cfg.channels} channel(s), sensor {board.sensor}, "
          f"{board.baud:g} baud (divider {info['uart_divider']}), log "
          f"{','.join(board.log_variables)} x {board.log_depth}, design hash "
          f"{sim.board.ident.design_hash}; Ctrl-C stops", flush=True)

    # Installed explicitly: a shell starts background jobs with SIGINT ignored, and Python then
    # installs no KeyboardInterrupt handler of its own.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, _on_sigterm)
    start_watch = _StartWatch() if args.fst_on_start else None
    tracing = False
    wall0 = time.perf_counter()
    last_report, last_periods = wall0, 0
    rtf_announced = False
    max_periods = (None if args.max_board_s is None
                   else int(round(args.max_board_s / cfg.period_s)))
    was_connected = [False] * len(endpoints)
    connected_at = [(0, 0.0)] * len(endpoints)      # (periods, wall) when a client came
    try:
        while max_periods is None or sim.periods < max_periods:
            if fst_window is not None:
                if sim.periods == fst_window[0] and not tracing:
                    sim.hw.trace(args.fst)
                    tracing = True
                elif sim.periods == fst_window[1] and tracing:
                    sim.hw.trace(None)
                    tracing = False
                    fst_window = None
                    gtkw = write_gtkw(args.fst, wave_groups(sim.board.design))
                    print(f"board-sim: wrote {args.fst} and {gtkw}", flush=True)
            out = sim.step()
            if sockets and sim.periods % ACCEPT_EVERY_PERIODS == 0:
                for e in sockets:
                    e.poll_accept()
            for i, e in enumerate(endpoints):
                if out:
                    e.write(out)
                data = e.read()
                if data:
                    sim.send(data)
                    if start_watch is not None and start_watch.feed(data):
                        start_watch = None
                        fst_window = (sim.periods + 1, sim.periods + 1 + args.fst_on_start)
                if e.connected != was_connected[i]:
                    was_connected[i] = e.connected
                    now = time.perf_counter()
                    if e.connected:
                        connected_at[i] = (sim.periods, now)
                        print(f"board-sim: client connected ({e.kind})", flush=True)
                    else:
                        board_s = (sim.periods - connected_at[i][0]) * cfg.period_s
                        wall_s = now - connected_at[i][1]
                        print(f"board-sim: client gone ({e.kind}) after {board_s:.3f} s of "
                              f"board time in {wall_s:.1f} s (RTF {board_s / wall_s:.3f})",
                              flush=True)
            now = time.perf_counter()
            if now - last_report >= (1.0 if not rtf_announced else REPORT_EVERY_S):
                rtf = (sim.periods - last_periods) * cfg.period_s / (now - last_report)
                if not rtf_announced:
                    print(f"board-sim: real-time factor {rtf:.3f}: run the host tool with "
                          f"--slack {suggested_slack(rtf)}", flush=True)
                    rtf_announced = True
                else:
                    print(f"board-sim: board time {sim.board_time_s:.3f} s, RTF {rtf:.3f}, "
                          f"{sim.hw.bytes_sent} bytes in, leds {sim.hw.leds:08b}", flush=True)
                last_report, last_periods = now, sim.periods
    except (KeyboardInterrupt, _Stop):
        pass
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        wall = time.perf_counter() - wall0
        if tracing:
            sim.hw.trace(None)
            gtkw = write_gtkw(args.fst, wave_groups(sim.board.design))
            print(f"board-sim: wrote {args.fst} and {gtkw} (window cut short)", flush=True)
        for e in endpoints:
            e.close()
        summary = {"periods": sim.periods, "board_s": sim.board_time_s, "wall_s": wall,
                   "rtf": sim.board_time_s / wall if wall > 0 else None,
                   "cycles": sim.hw.cycles, "framing_errors": sim.hw.framing_errors,
                   "first_core_conversion": (sim.first_core_conversion()
                                             if args.record is not None else None),
                   "bytes_to_board": sim.hw.bytes_sent, "board": info,
                   "design": design.describe(),
                   "dropped_bytes": {e.kind: e.dropped_bytes for e in endpoints}}
        if args.record is not None:
            path = pathlib.Path(args.record)
            path.parent.mkdir(parents=True, exist_ok=True)
            np.savez(path, **sim.records())
            path.with_suffix(".json").write_text(json.dumps(summary, indent=1, default=str))
        sim.close()
        print(f"board-sim: stopped after {sim.board_time_s:.3f} s of board time in "
              f"{wall:.1f} s (RTF {summary['rtf'] or 0:.3f})", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
