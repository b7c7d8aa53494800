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

The simulation itself (:class:`~sim.board_sim.simulation.BoardSimulation`, its time mapping and
:class:`~sim.board_sim.simulation.BoardLink`, which drives it from Python without a port) is in
:mod:`sim.board_sim.simulation`, the endpoints in :mod:`sim.board_sim.endpoints`. ``--record``
saves what the core read per conversion, the coil voltages and the true positions (``.npz``), so a
run can be replayed through the :class:`gen.model.IntModel` (:mod:`sim.board_sim.replay`).
"""

import json
import math
import os
import pathlib
import signal
import sys
import time

import numpy as np

from boards.host import protocol
from gen import cli, design_file
from gen.board import LOG_VARIABLES
from hdl._validating import check_only
from hdl.board import BoardTop
from hdl.io import Command
from sim.board_sim.endpoints import PtyEndpoint, SocketEndpoint, is_loopback
from sim.board_sim.simulation import BoardSimulation
from sim.plant import PlantConfig, add_plant_arguments, apply_plant_options, plant_options
from sim.rtl import REPO, wave_groups, write_gtkw

__all__ = ["suggested_slack", "build_parser", "board_overrides", "bench", "main"]

#: Wall seconds between the progress lines (board time, RTF, bytes moved).
REPORT_EVERY_S = 5.0
#: Periods between accept() polls of a socket listener (a system call each).
ACCEPT_EVERY_PERIODS = 64
#: The board's bytes go to the clients in batches: a write to a pty or a socket costs a
#: system call and wakes the client, about as much as simulating a period
#: (docs/board_sim_speed.md), and a log readout at 115,200 baud sends a byte every two periods
#: or so. A batch is written when the line has been idle for two byte times (a reply is
#: over: the client waits for whole replies), when it holds WRITE_BATCH_BYTES, or when its
#: first byte is WRITE_BATCH_PERIODS periods old (the most a byte waits: 1.5 ms of board time
#: at the 48 us period, far below the host tool's timeouts).
WRITE_BATCH_BYTES = 256
WRITE_BATCH_PERIODS = 32


def suggested_slack(rtf):
    """Timeout multiplier for the host tool at real-time factor ``rtf`` (a factor 2 of margin
    for a loaded machine), at least 1."""
    return max(1, math.ceil(2.0 / max(rtf, 1e-6)))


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

    endpoints = _open_endpoints(args, sim)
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
    outbox = _Outbox(endpoints, idle_periods=max(1, math.ceil(
        2 * 10 * sim.hw.uart_bit_cycles / sim.hw.period_cycles)))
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
            outbox.add(sim.step(), sim.periods)
            if sockets and sim.periods % ACCEPT_EVERY_PERIODS == 0:
                for e in sockets:
                    e.poll_accept()
            for i, e in enumerate(endpoints):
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
        outbox.flush()
        _finish(args, sim, endpoints, info, design, time.perf_counter() - wall0, tracing)
    return 0


class _Outbox:
    """The board's bytes on their way to every endpoint, written in batches
    (:data:`WRITE_BATCH_BYTES`, :data:`WRITE_BATCH_PERIODS`); ``idle_periods``: the periods
    without a byte after which the line counts as idle (two byte times, rounded up)."""

    def __init__(self, endpoints, idle_periods):
        self.endpoints = endpoints
        self.idle_periods = idle_periods
        self.pending = bytearray()
        self.since = 0              # the period of the oldest byte pending
        self.last = 0               # the period of the newest

    def add(self, data, period):
        if data:
            if not self.pending:
                self.since = period
            self.pending += data
            self.last = period
        if self.pending and (len(self.pending) >= WRITE_BATCH_BYTES
                             or period - self.since >= WRITE_BATCH_PERIODS
                             or period - self.last >= self.idle_periods):
            self.flush()

    def flush(self):
        if self.pending:
            data = bytes(self.pending)
            for e in self.endpoints:
                e.write(data)
            self.pending.clear()


def _open_endpoints(args, sim):
    """The serial endpoints ``--port-kind`` asks for (a socket off loopback with a warning)."""
    endpoints = []
    if args.port_kind in ("pty", "both"):
        endpoints.append(PtyEndpoint())
    if args.port_kind in ("socket", "both"):
        if not is_loopback(args.bind):
            print(f"board-sim: WARNING: listening on {args.bind}, not loopback: anyone who can "
                  f"reach this port can drive the simulated board (the link has no "
                  f"authentication)", flush=True)
        try:
            endpoints.append(SocketEndpoint(args.bind, args.port))
        except OSError as exc:
            sim.close()
            raise cli.UserError(f"--bind {args.bind} --port {args.port}: cannot listen there "
                                f"({exc}); choose another --port (0: any free one)") from exc
    return endpoints


def _finish(args, sim, endpoints, info, design, wall, tracing):
    """At the end of a run (stopped or not): the open FST window closed, the endpoints closed,
    the ``--record`` saved with its summary, the harness closed, the last line printed."""
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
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


if __name__ == "__main__":
    raise SystemExit(main())
