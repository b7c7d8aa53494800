"""Host tool: run the paper's single-actuator experiment on the board and save the log.

``python -m boards.host.tool --port /dev/ttyUSB0 --target 38228`` sets the target (sensor counts),
starts the maneuver, waits for the logger's record (2,047 ticks), reads it over the link and
writes ``log.csv`` and ``log.png`` (the logged variables against time, in mm, mm/s, m/s^2 and V
with the counts on a second axis) into ``--out``.
``--status`` only prints the status; ``--clear`` clears latched watchdog faults first.
``--trials N`` runs the Table V protocol instead: N random targets (``--seed``; the same draw as
``make table5``'s, :func:`gen.stimulus.draw_targets`), one maneuver and log each, saved in
``--out/trial_NNN/`` with a ``trials.csv`` index.

``--port`` is a serial device or any pyserial URL: ``/dev/ttyUSB0`` for the DE0-Nano's USB-serial
adapter, ``/dev/pts/N`` or ``socket://localhost:PORT`` for the simulated board
(``python -m sim.board_sim``). Every response timeout and wait is wall-clock time sized for the
real board; ``--slack K`` multiplies all of them by K for a board that runs K times slower than
real time (the board simulation prints the K it needs), never changing the defaults.

The board is reached through a :class:`Link` (bytes in, bytes out, sleep): :class:`SerialLink`
is a pyserial port; the whole-board simulation (``tests/tb/board_tb.py``) passes a link that
drives the simulated UART pins, so the same :class:`Board` and :func:`run_experiment` code runs
against the simulated board.

The board says what it runs: on connect the tool asks IDENT (:class:`hdl.io.link_format.Ident`)
and decodes the log from the answer (:meth:`hdl.io.logger.LogLayout.from_ident`), with no design
given. With ``--design FILE`` (or ``--preset NAME``) it first checks that the board runs that
design and refuses in one line (exit 1) when the board's design hash differs, naming both hashes
and the fields that differ. ``--ident`` prints what the board says; ``--load-gains`` sends new
gains to a board built with run-time gains (LOAD_GAINS), from a design file or as
``wc=... wo=... b=...`` on the board's design; ``--list-ports`` lists the serial ports.
"""

import csv
import pathlib
import time

from boards.host import protocol
from gen import cli, design_file
from gen.board import BoardConfig
from gen.checks import check_real
from gen.config import AdrcConfig
from gen.design import derive
from gen.progress import Progress
from gen.stimulus import draw_targets
from hdl.board import board_ident
from hdl.core import GAIN_NAMES
from hdl.io import (
    MAX_RESPONSE_PAYLOAD,
    RESPONSE_FLAG,
    TARGET_CHANNELS,
    Command,
    Fault,
    Flag,
    LogLayout,
    Result,
    baud_divider,
)

__all__ = ["Link", "SerialLink", "Board", "LinkError", "DesignMismatch", "BoardRefused",
           "check_design",
           "parse_gain_spec", "load_gains", "run_experiment", "run_trials", "write_csv",
           "plot_log", "add_host_design_options", "build_parser", "main"]

# The board's defaults (its baud rate) have one home: gen.board.BoardConfig.
_BOARD = BoardConfig()


class LinkError(RuntimeError):
    """No valid response to a request (after the retries)."""


class DesignMismatch(LinkError):
    """The board runs another design than the one the user gave."""


class BoardRefused(LinkError):
    """The board answers but cannot do what was asked (LOAD_GAINS on a fixed-gain build)."""


class Link:
    """Byte transport to the board (interface)."""

    def write(self, data):
        raise NotImplementedError

    def read(self, timeout_s):
        """Bytes received within ``timeout_s`` (returns early with what has arrived; may be
        empty)."""
        raise NotImplementedError

    def sleep(self, seconds):
        raise NotImplementedError


class SerialLink(Link):
    """A pyserial port (8N1)."""

    def __init__(self, port, baud=_BOARD.baud):
        import serial
        self.serial = serial.serial_for_url(port, baudrate=baud, bytesize=8, parity="N",
                                            stopbits=1, timeout=0)

    def write(self, data):
        self.serial.write(bytes(data))
        self.serial.flush()

    def read(self, timeout_s):
        self.serial.timeout = timeout_s
        first = self.serial.read(1)
        if not first:
            return b""
        self.serial.timeout = 0
        return first + self.serial.read(4096)

    def sleep(self, seconds):
        time.sleep(seconds)

    def close(self):
        self.serial.close()


class Board:
    """Requests to the board, one response each.

    Parameters
    ----------
    link : Link
    baud : float
        Line rate, to size the response timeouts (frame time x 2 + ``slack_s``).
    slack_s : float
        Extra time allowed for a response (USB-serial latency on a real host).
    timeout_scale : float
        Multiplies every wall-clock timeout and wait (response timeouts, the retry gap, the
        polling of :func:`run_experiment`): 1 for a real board, about 1 / real-time factor for a
        simulated one.
    retries : int
        Resends of an unanswered request. The host waits ``gap_s`` (more than the board's
        inter-byte timeout) before a resend, so a partial frame in the board's parser is
        dropped first.
    gap_s : float
    """

    def __init__(self, link, *, baud=_BOARD.baud, slack_s=0.05, timeout_scale=1.0, retries=2,
                 gap_s=None):
        check_real("timeout_scale", timeout_scale, 1.0, 1e6)
        self.link = link
        self.baud = baud
        self.slack_s = slack_s
        self.timeout_scale = timeout_scale
        self.retries = retries
        self.gap_s = (40 * 10 / baud if gap_s is None else gap_s) * timeout_scale
        self.decoder = protocol.FrameDecoder(max_payload=MAX_RESPONSE_PAYLOAD, requests=False)

    def _frame_time(self, payload_bytes):
        return (payload_bytes + 6) * 10 / self.baud

    def request(self, frame, command, *, response_bytes=1):
        """Send ``frame`` and return the response frame to ``command``."""
        timeout = (2 * (self._frame_time(len(frame) - 6) + self._frame_time(response_bytes))
                   + self.slack_s) * self.timeout_scale
        for attempt in range(self.retries + 1):
            if attempt:
                self.decoder.timeout()
                self.link.sleep(self.gap_s)
            self.link.write(frame)
            while True:
                data = self.link.read(timeout)
                if not data:
                    break
                for got in self.decoder.feed(data):
                    if got.command == command | RESPONSE_FLAG:
                        return got
        raise LinkError(f"no response to {Command(command).name} after {self.retries + 1} "
                        f"attempts")

    def _result(self, frame, command):
        return protocol.decode_result(self.request(frame, command), command)

    def set_targets(self, targets_counts):
        targets = list(targets_counts) + [0] * (TARGET_CHANNELS - len(targets_counts))
        return self._result(protocol.set_targets(*targets), Command.SET_TARGETS)

    def start(self):
        return self._result(protocol.start(), Command.START)

    def clear_faults(self):
        return self._result(protocol.clear_faults(), Command.CLEAR_FAULTS)

    def load_gain(self, index, raw_value):
        return self._result(protocol.load_gains(index, raw_value), Command.LOAD_GAINS)

    def ident(self):
        """What the board says it runs (:class:`~hdl.io.link_format.Ident`)."""
        frame = self.request(protocol.ident(), Command.IDENT,
                             response_bytes=MAX_RESPONSE_PAYLOAD)
        try:
            return protocol.decode_ident(frame)
        except ValueError as exc:
            raise LinkError(f"the board's IDENT answer: {exc}") from None

    def status(self):
        return protocol.decode_status(self.request(protocol.read_status(), Command.READ_STATUS,
                                                   response_bytes=32))

    def read_log(self, layout, count=None, progress=None):
        """The first ``count`` (default ``layout.depth``) entries, decoded; ``progress``
        (:class:`gen.progress.Progress`-like, optional) is told of each block read."""
        count = layout.depth if count is None else count
        entries = []
        for block in range(-(-count // layout.block_entries)):
            frame = self.request(protocol.read_log(block), Command.READ_LOG,
                                 response_bytes=MAX_RESPONSE_PAYLOAD)
            entries += layout.decode(protocol.decode_log_block(frame))
            if progress is not None:
                progress.update()
        return entries[:count]


def check_design(ident, design):
    """Raise :class:`DesignMismatch` (one line) unless the board's ``ident`` is that of
    ``design`` (a :class:`gen.design_file.DesignFile`)."""
    expected = board_ident(design.controller, design.board, design.core)
    differ = expected.differences(ident)
    if differ:
        raise DesignMismatch(
            f"the board runs design {ident.design_hash}, not {expected.design_hash} of "
            f"{design.source}: {', '.join(differ)} differ")


#: Controller fields ``--load-gains`` takes on the command line (the ones the gains depend on).
GAIN_FIELDS = ("wc", "wo", "b")


def parse_gain_spec(spec, built):
    """The controller whose gains ``--load-gains spec`` loads: a design file's, or the built
    design's ``built`` (an AdrcConfig) with ``wc=... wo=... b=...`` changed; its gains must
    fit the built coefficient formats (:func:`gen.design_file.gain_words`)."""
    if len(spec) == 1 and "=" not in spec[0]:
        cfg = design_file.load(spec[0]).controller
        design_file.gain_words(derive(built), cfg)
        return cfg
    changes = {}
    for item in spec:
        key, sep, value = item.partition("=")
        if not sep or key not in GAIN_FIELDS:
            raise design_file.DesignFileError(
                f"--load-gains {item!r} must be a design file or NAME=VALUE with NAME one of "
                f"{', '.join(GAIN_FIELDS)}")
        try:
            changes[key] = float(value)
        except ValueError:
            raise design_file.DesignFileError(
                f"--load-gains {key} = {value!r} must be a number") from None
    try:
        cfg = built.replace(**changes)
        derive(cfg)
    except (TypeError, ValueError) as exc:
        raise design_file.DesignFileError(f"--load-gains: {exc}") from None
    design_file.gain_words(derive(built), cfg)      # they must fit the built formats
    return cfg


def load_gains(board, ident, built, cfg):
    """Send ``cfg``'s gains, in the coefficient formats of the board's design ``built`` (an
    AdrcConfig), with LOAD_GAINS; returns ``[(name, raw), ...]``. A board built without
    run-time gains is refused (:class:`LinkError`) before anything is sent."""
    if not ident.runtime_gains:
        raise BoardRefused("the board was built without run-time gains ([core] runtime_gains = "
                        "false): LOAD_GAINS refused")
    words = design_file.gain_words(derive(built), cfg)
    for name, raw in words:
        result = board.load_gain(GAIN_NAMES.index(name), raw)
        if result != Result.OK:
            raise LinkError(f"LOAD_GAINS {name} = {raw} answered {result.name}")
    return words


def run_experiment(board, layout, targets_counts, *, poll_s=0.02, timeout_s=5.0,
                   clear_faults=False, progress=False):
    """Set the targets, start, wait for the complete record and read it.

    ``poll_s`` and ``timeout_s`` are real-board times, scaled by ``board.timeout_scale``.
    Returns ``(entries, status)``: the decoded log and the status after the record was full.
    Raises :class:`LinkError` when the board refuses the start or the record does not fill.
    ``progress``: report the log readout on stderr (:class:`gen.progress.Progress`).
    """
    poll_s *= board.timeout_scale
    timeout_s *= board.timeout_scale
    if clear_faults:
        board.clear_faults()
    result = board.set_targets(targets_counts)
    if result != Result.OK:
        raise LinkError(f"SET_TARGETS answered {result.name}")
    result = board.start()
    if result != Result.OK:
        raise LinkError(f"START answered {result.name} (faults: {board.status()['faults']:#06x})")
    waited = 0.0
    while True:
        board.link.sleep(poll_s)
        waited += poll_s
        status = board.status()
        if status["flags"] & Flag.LOG_FULL:
            break
        if waited > timeout_s:
            raise LinkError(f"log not full after {timeout_s} s: {status}")
    if not progress:
        return board.read_log(layout), status
    with Progress("log readout", -(-layout.depth // layout.block_entries), unit="block") as bar:
        return board.read_log(layout, progress=bar), status


def run_trials(board, layout, targets, out_dir, period_s, *, clear_faults=False, log=print,
               progress=None):
    """The Table V protocol: one :func:`run_experiment` per row of ``targets``, each log saved
    as ``out_dir/trial_NNN/log.csv`` and ``log.png``; ``out_dir/trials.csv`` lists the trials.
    ``progress`` (:class:`gen.progress.Progress`-like, optional) is told of each trial.

    Returns the list of trial directories.
    """
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows, dirs = [], []
    for k, target in enumerate(targets):
        entries, status = run_experiment(board, layout, list(target),
                                         clear_faults=clear_faults and k == 0)
        trial = out_dir / f"trial_{k:03d}"
        trial.mkdir(exist_ok=True)
        write_csv(trial / "log.csv", entries, layout, period_s)
        plot_log(trial / "log.png", entries, layout, period_s)
        first, last = entries[0].get("y"), entries[-1].get("y")
        rows.append([k, *target, first, last, status["faults"], trial.name])
        dirs.append(trial)
        log(f"trial {k}: target {list(target)}, y {first} -> {last}: {trial}")
        if progress is not None:
            progress.update()
    with (out_dir / "trials.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["trial", *(f"target_{i}" for i in range(len(targets[0]))), "first_y",
                    "last_y", "faults", "log"])
        w.writerows(rows)
    return dirs


def write_csv(path, entries, layout, period_s):
    path = pathlib.Path(path)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["tick", "time_s", *layout.names])
        for k, e in enumerate(entries):
            w.writerow([k, f"{k * period_s:.9g}", *(repr(e[n]) for n in layout.names)])
    return path


def _log_scales(cfg, period_s):
    """Per logged variable: (label, physical unit, counts unit, counts -> physical, inverse),
    the cosim's units (:func:`sim.cosim.plot_fig9`): positions in mm from the stroke centre,
    velocity in mm/s, disturbance in m/s^2, voltage in V (no counts axis)."""
    per_mm = cfg.sensor_gain_counts_per_um * 1000.0
    centre = (cfg.sensor_max_counts + 1) // 2

    def position(name):
        return (name, "mm", "counts", lambda c: (c - centre) / per_mm,
                lambda mm: mm * per_mm + centre)

    return {
        "y": position("y, measured position"),
        "ref": position("ref, profile reference"),
        "z1": position("z1, estimated position"),
        "z2": ("z2, estimated velocity", "mm/s", "counts/tick",
               lambda c: c / per_mm / period_s, lambda v: v * per_mm * period_s),
        "z3": ("z3, estimated disturbance", "m/s^2", "counts/tick^2",
               lambda c: c / per_mm / period_s ** 2 / 1e3,
               lambda a: a * 1e3 * per_mm * period_s ** 2),
        "u": ("u, control voltage", "V", None, None, None),
    }


def plot_log(path, entries, layout, period_s, *, cfg=None):
    """Plot a board log: one panel per logged variable against time after START, in the
    cosim's units on the left and the logged counts on a second axis on the right.

    ``cfg`` (a :class:`gen.config.AdrcConfig`) gives the sensor gain and the stroke centre;
    default :class:`~gen.config.AdrcConfig`'s defaults (every preset's values).
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    cfg = AdrcConfig() if cfg is None else cfg
    scales = _log_scales(cfg, period_s)
    names = layout.names
    t_ms = np.arange(len(entries)) * period_s * 1e3
    fig, axes = plt.subplots(len(names), 1, sharex=True, figsize=(8, 2.0 * len(names)))
    axes = axes if len(names) > 1 else [axes]
    for ax, name in zip(axes, names):
        label, unit, counts_unit, to_unit, from_unit = scales[name]
        counts = np.array([e[name] for e in entries], dtype=float)
        ax.plot(t_ms, counts if to_unit is None else to_unit(counts), lw=0.8)
        ax.set_title(label, fontsize=9)
        ax.set_ylabel(unit)
        ax.grid(True, lw=0.3)
        if to_unit is not None:
            ax.secondary_yaxis("right", functions=(from_unit, to_unit)).set_ylabel(counts_unit)
    axes[-1].set_xlabel("time after START (ms)")
    fig.suptitle(f"Board log, channel {layout.channel}: {len(entries)} ticks of "
                 f"{period_s * 1e6:g} us")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return pathlib.Path(path)


def add_host_design_options(ap):
    """The host tool's design options: ``--design``/``--preset`` (checked against the board's
    IDENT), ``--ident``, ``--load-gains``, ``--list-ports``."""
    design_file.add_design_arguments(ap, default_preset=None)
    ap.add_argument("--ident", action="store_true", help="print what the board says it runs")
    ap.add_argument("--load-gains", nargs="+", metavar="SPEC", default=None, type=cli.pattern(
        r"(wc|wo|b)=\S+|[^=\s]+\.toml", "a design file (.toml) or wc=, wo=, b= with a value",
        "wc=480", "my_rig.toml"),
                    help="load gains into a run-time-gains board: a design file, or "
                         "wc=... wo=... b=... on the board's design (--design/--preset)")
    ap.add_argument("--list-ports", action="store_true", help="list the serial ports and exit")


def build_parser():
    ap = cli.Parser(prog="python -m boards.host.tool", description=__doc__.splitlines()[0])
    ap.add_argument("--port", default=None, type=cli.pattern(
        r"\S+", "a serial device or pyserial URL", "/dev/ttyUSB0", "socket://localhost:5000",
        "loop://"), help="serial port or pyserial URL (required unless --list-ports)")
    ap.add_argument("--baud", type=cli.real_range(300, 25e6, note=(
        "the board's divider is checked against its clock as well")), default=None,
                    help=f"line rate (default: the design's, else {_BOARD.baud:g})")
    add_host_design_options(ap)
    ap.add_argument("--target", type=cli.int_range(0, 65535, note="16-bit sensor counts"),
                    action="append", help="target in sensor counts, once per channel")
    ap.add_argument("--status", action="store_true", help="print the status and exit")
    ap.add_argument("--clear", action="store_true", help="clear watchdog faults first")
    ap.add_argument("--out", default="build/experiment", type=cli.output_dir())
    ap.add_argument("--slack", type=cli.real_range(1.0, 1e6), default=1.0,
                    help="multiply every timeout and wait by this (a simulated board slower "
                         "than real time; default 1: the real board)")
    ap.add_argument("--trials", type=cli.int_range(1, 100_000, note=(
        "Table V has 200; a bound against a typo starting a days-long run")), default=None,
                    help="Table V protocol: this many random targets, one log each")
    ap.add_argument("--seed", type=cli.int_range(0, 2**63 - 1), default=5,
                    help="--trials: seed of the targets")
    ap.add_argument("--target-half-mm", type=cli.real_range(0.0, 6.0, low_open=True, note=(
        "the stroke is +-6 mm")), default=5.5,
                    help="--trials: targets within +-this of the stroke centre")
    ap.add_argument("--centre-counts", type=cli.int_range(0, 65535, note="16-bit sensor counts"),
                    default=None,
                    help="--trials: sensor reading at the stroke centre (default: mid-range)")
    return ap


def list_ports():
    """The serial ports pyserial finds, one line each."""
    from serial.tools import list_ports as lp
    ports = sorted(lp.comports(), key=lambda p: p.device)
    if not ports:
        return ["no serial ports found"]
    return [f"{p.device}: {p.description}" for p in ports]


def _print_ident(ident):
    print(f"{'link format':>16}: {ident.version}")
    print(f"{'design hash':>16}: {ident.design_hash}")
    print(f"{'channels':>16}: {ident.channels}")
    print(f"{'period':>16}: {ident.tick_cycles} cycles at {ident.clock_hz:g} Hz "
          f"({ident.period_s * 1e6:g} us)")
    print(f"{'run-time gains':>16}: {'yes' if ident.runtime_gains else 'no'}")
    fields = ", ".join(f"{name} {q}" for name, q in ident.log_fields)
    print(f"{'log':>16}: channel {ident.log_channel}, {ident.log_depth} entries: {fields}")
    print(f"{'formats':>16}: " + ", ".join(f"{name} {q}" for name, q in ident.formats))


def main(argv=None):
    return cli.run(build_parser(), _main, argv)


def _main(args):
    if args.list_ports:
        print("\n".join(list_ports()))
        return 0
    if args.port is None:
        raise cli.UsageError("--port is required (--list-ports lists them)")
    if args.trials is not None and args.target:
        raise cli.UsageError("--trials draws its own targets: give no --target")
    design = design_file.resolve_design(args)
    # the design the board is built from: for the gain formats and the stroke's numbers
    known = design or design_file.preset("experiment")
    with cli.usage_errors(None):
        gains_cfg = (parse_gain_spec(args.load_gains, known.controller)
                     if args.load_gains else None)
    baud = args.baud if args.baud is not None else known.board.baud
    with cli.usage_errors(f"--baud {baud:g}"):
        baud_divider(known.controller.clock_hz, baud)
    link = open_link(args.port, baud)
    board = Board(link, baud=baud, timeout_scale=args.slack)
    try:
        return _run(args, board, design, known, gains_cfg)
    except (DesignMismatch, BoardRefused) as exc:
        raise cli.UserError(str(exc)) from exc
    except LinkError as exc:
        raise cli.UserError(f"--port {args.port}: {exc}: the board does not answer; check that "
                            f"it is programmed, powered and on this port at {baud:g} baud "
                            f"(a simulated board: give the --slack it prints)") from exc
    finally:
        link.close()


def _run(args, board, design, known, gains_cfg):
    ident = board.ident()
    if design is not None:
        check_design(ident, design)
    if args.ident:
        _print_ident(ident)
        return 0
    if gains_cfg is not None:
        if design is None and ident.design_hash != known.hash:
            raise LinkError(f"the board runs design {ident.design_hash}, not the experiment "
                            f"preset's {known.hash}: give its design file with --design for "
                            f"the gain formats")
        words = load_gains(board, ident, known.controller, gains_cfg)
        print(f"loaded {len(words)} gains (wc {gains_cfg.wc:g}, wo {gains_cfg.wo:g}, "
              f"b {gains_cfg.b:g}): " + ", ".join(f"{n} = {r}" for n, r in words))
        if not (args.target or args.trials or args.status):
            return 0
    layout = LogLayout.from_ident(ident)
    period_s = ident.period_s
    cfg = known.controller
    if args.trials is not None:
        centre = ((cfg.sensor_max_counts + 1) // 2 if args.centre_counts is None
                  else args.centre_counts)
        targets = draw_targets(args.trials, ident.channels, args.seed, args.target_half_mm,
                               cfg.sensor_gain_counts_per_um, centre)
        with Progress("trials", len(targets), unit="trial") as bar:
            run_trials(board, layout, targets, args.out, period_s, clear_faults=args.clear,
                       log=bar.write, progress=bar)
        print(pathlib.Path(args.out) / "trials.csv")
        return 0
    if args.status or not args.target:
        status = board.status()
        for key, value in status.items():
            print(f"{key:>16}: {value}")
        print(f"{'fault bits':>16}: {Fault(status['faults'] & 0xFF)!r}")
        return 0
    if len(args.target) != ident.channels:
        raise cli.UsageError(f"--target: {len(args.target)} given, the board runs "
                             f"{ident.channels} channel(s): give one --target per channel")
    entries, status = run_experiment(board, layout, args.target, clear_faults=args.clear,
                                     progress=True)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(write_csv(out / "log.csv", entries, layout, period_s))
    print(plot_log(out / "log.png", entries, layout, period_s, cfg=cfg))
    return 0


def open_link(port, baud):
    """A :class:`SerialLink` on ``port``; :class:`gen.cli.UserError` saying what to check when
    it cannot be opened (no such device, nothing listening at a socket URL)."""
    import serial
    try:
        return SerialLink(port, baud)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise cli.UserError(f"--port {port}: cannot open it ({exc}); check the device name "
                            f"(ls /dev/ttyUSB*), that you may use it (the dialout group), or for "
                            f"a simulated board the URL python -m sim.board_sim printed") from exc


if __name__ == "__main__":
    raise SystemExit(main())
