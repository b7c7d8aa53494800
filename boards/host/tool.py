"""Host tool: run the paper's single-actuator experiment on the board and save the log.

``python -m boards.host.tool --port /dev/ttyUSB0 --target 38228`` sets the target (sensor counts),
starts the maneuver, waits for the logger's record (2,047 ticks), reads it over the link and
writes ``log.csv`` and ``log.png`` (y and the reference, z2, z3, u against time) into ``--out``.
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

import argparse
import csv
import pathlib
import sys
import time

from boards.host import protocol
from gen import design_file
from gen.board import BoardConfig
from gen.checks import check_int, check_real
from gen.design import derive
from gen.stimulus import draw_targets
from hdl.board import board_ident
from hdl.core import GAIN_NAMES
from hdl.io.link_format import (
    MAX_RESPONSE_PAYLOAD,
    RESPONSE_FLAG,
    TARGET_CHANNELS,
    Command,
    Fault,
    Flag,
    Result,
)
from hdl.io.logger import LogLayout

__all__ = ["Link", "SerialLink", "Board", "LinkError", "DesignMismatch", "check_design",
           "parse_gain_spec", "load_gains", "run_experiment", "run_trials", "write_csv",
           "plot_log", "add_host_design_options", "main"]

# The board's defaults (its baud rate) have one home: gen.board.BoardConfig.
_BOARD = BoardConfig()


class LinkError(RuntimeError):
    """No valid response to a request (after the retries)."""


class DesignMismatch(LinkError):
    """The board runs another design than the one the user gave."""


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

    def read_log(self, layout, count=None):
        """The first ``count`` (default ``layout.depth``) entries, decoded."""
        count = layout.depth if count is None else count
        entries = []
        for block in range(-(-count // layout.block_entries)):
            frame = self.request(protocol.read_log(block), Command.READ_LOG,
                                 response_bytes=MAX_RESPONSE_PAYLOAD)
            entries += layout.decode(protocol.decode_log_block(frame))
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
        raise LinkError("the board was built without run-time gains ([core] runtime_gains = "
                        "false): LOAD_GAINS refused")
    words = design_file.gain_words(derive(built), cfg)
    for name, raw in words:
        result = board.load_gain(GAIN_NAMES.index(name), raw)
        if result != Result.OK:
            raise LinkError(f"LOAD_GAINS {name} = {raw} answered {result.name}")
    return words


def run_experiment(board, layout, targets_counts, *, poll_s=0.02, timeout_s=5.0,
                   clear_faults=False):
    """Set the targets, start, wait for the complete record and read it.

    ``poll_s`` and ``timeout_s`` are real-board times, scaled by ``board.timeout_scale``.
    Returns ``(entries, status)``: the decoded log and the status after the record was full.
    Raises :class:`LinkError` when the board refuses the start or the record does not fill.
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
    return board.read_log(layout), status


def run_trials(board, layout, targets, out_dir, period_s, *, clear_faults=False, log=print):
    """The Table V protocol: one :func:`run_experiment` per row of ``targets``, each log saved
    as ``out_dir/trial_NNN/log.csv`` and ``log.png``; ``out_dir/trials.csv`` lists the trials.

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


def plot_log(path, entries, layout, period_s):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    names = layout.names
    t_ms = [k * period_s * 1e3 for k in range(len(entries))]
    fig, axes = plt.subplots(len(names), 1, sharex=True, figsize=(7, 1.8 * len(names)))
    axes = axes if len(names) > 1 else [axes]
    units = {"y": "counts", "ref": "counts", "z1": "counts", "z2": "counts/tick",
             "z3": "counts/tick^2", "u": "V"}
    for ax, name in zip(axes, names):
        ax.plot(t_ms, [e[name] for e in entries], lw=0.8)
        ax.set_ylabel(f"{name} [{units[name]}]")
        ax.grid(True, lw=0.3)
    axes[-1].set_xlabel("time after START [ms]")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return pathlib.Path(path)


def add_host_design_options(ap):
    """The host tool's design options: ``--design``/``--preset`` (checked against the board's
    IDENT), ``--ident``, ``--load-gains``, ``--list-ports``."""
    design_file.add_design_arguments(ap, default_preset=None)
    ap.add_argument("--ident", action="store_true", help="print what the board says it runs")
    ap.add_argument("--load-gains", nargs="+", metavar="SPEC", default=None,
                    help="load gains into a run-time-gains board: a design file, or "
                         "wc=... wo=... b=... on the board's design (--design/--preset)")
    ap.add_argument("--list-ports", action="store_true", help="list the serial ports and exit")


def _parser():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--port", default=None, help="serial port or pyserial URL")
    ap.add_argument("--baud", type=float, default=None,
                    help=f"line rate (default: the design's, else {_BOARD.baud:g})")
    add_host_design_options(ap)
    ap.add_argument("--target", type=int, action="append",
                    help="target in sensor counts, once per channel")
    ap.add_argument("--status", action="store_true", help="print the status and exit")
    ap.add_argument("--clear", action="store_true", help="clear watchdog faults first")
    ap.add_argument("--out", default="build/experiment")
    ap.add_argument("--slack", type=float, default=1.0,
                    help="multiply every timeout and wait by this (a simulated board slower "
                         "than real time; default 1: the real board)")
    ap.add_argument("--trials", type=int, default=None,
                    help="Table V protocol: this many random targets, one log each")
    ap.add_argument("--seed", type=int, default=5, help="--trials: seed of the targets")
    ap.add_argument("--target-half-mm", type=float, default=5.5,
                    help="--trials: targets within +-this of the stroke centre")
    ap.add_argument("--centre-counts", type=int, default=None,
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
    ap = _parser()
    args = ap.parse_args(argv)
    if args.list_ports:
        print("\n".join(list_ports()))
        return 0
    if args.port is None:
        ap.error("--port is required (--list-ports lists them)")
    try:
        check_real("--slack", args.slack, 1.0, 1e6)
        if args.trials is not None:
            check_int("--trials", args.trials, 1, 100_000)
    except ValueError as exc:
        ap.error(str(exc))
    if args.trials is not None:
        if args.target:
            ap.error("--trials draws its own targets: give no --target")
    try:
        design = (design_file.resolve_design(args) if args.design or args.preset else None)
        # the design the board is built from: for the gain formats and the stroke's numbers
        known = design or design_file.preset("experiment")
        gains_cfg = (parse_gain_spec(args.load_gains, known.controller)
                     if args.load_gains else None)
    except design_file.DesignFileError as exc:
        ap.error(str(exc))
    baud = args.baud if args.baud is not None else known.board.baud
    link = SerialLink(args.port, baud)
    board = Board(link, baud=baud, timeout_scale=args.slack)
    try:
        return _run(args, board, design, known, gains_cfg)
    except LinkError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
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
        run_trials(board, layout, targets, args.out, period_s, clear_faults=args.clear)
        print(pathlib.Path(args.out) / "trials.csv")
        return 0
    if args.status or not args.target:
        status = board.status()
        for key, value in status.items():
            print(f"{key:>16}: {value}")
        print(f"{'fault bits':>16}: {Fault(status['faults'] & 0xFF)!r}")
        return 0
    entries, status = run_experiment(board, layout, args.target, clear_faults=args.clear)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(write_csv(out / "log.csv", entries, layout, period_s))
    print(plot_log(out / "log.png", entries, layout, period_s))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
