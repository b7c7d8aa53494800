"""The host link's frame format: one definition for the gateware (:mod:`hdl.io.link`) and the
host (:mod:`boards.host.protocol`).

Frame (all multi-byte fields big-endian)::

    SYNC (0xA5) | COMMAND | LENGTH | PAYLOAD (LENGTH bytes) | CRC16 (2 bytes, MSB first)

The CRC is CRC-16/IBM-3740 (a.k.a. CRC-16/CCITT-FALSE: polynomial 0x1021, init 0xFFFF, no
reflection, no final XOR) over COMMAND, LENGTH and PAYLOAD. Its non-zero initial value makes a run
of zero bytes after a spurious sync fail the check; with no final XOR the residue after the
appended CRC is 0, which the gateware checks with :class:`amaranth.lib.crc.Processor`'s
``match_detected``. Responses carry the request's command with :data:`RESPONSE_FLAG` set.

Every request is answered by exactly one response (:mod:`hdl.io.dispatch`): READ_STATUS with the
status fields, READ_LOG with a block of log entries, IDENT with the board's :class:`Ident`, every
other command with one :class:`Result` byte.

:data:`LINK_FORMAT_VERSION` numbers this format (frames, commands, status and IDENT payloads):
it is bumped when any of them changes, so a host can refuse a board it cannot read.
"""

import dataclasses
import enum
import struct

from amaranth.lib import crc

from gen.board import LOG_VARIABLES
from gen.fixed import Q

__all__ = ["SYNC", "CRC_PARAMETERS", "RESPONSE_FLAG", "Command", "Result", "REQUEST_LENGTH",
           "MAX_REQUEST_PAYLOAD", "MAX_RESPONSE_PAYLOAD", "STATUS_FIELDS", "STATUS_LENGTH",
           "TARGET_CHANNELS", "Fault", "Flag", "LINK_FORMAT_VERSION", "Ident"]

SYNC = 0xA5
#: One parameter set drives both ``compute()`` on the host and ``create()`` in the gateware.
CRC_PARAMETERS = crc.catalog.CRC16_IBM_3740(data_width=8)
RESPONSE_FLAG = 0x80
TARGET_CHANNELS = 3
#: Version of the link format (bump it when a frame, command or payload changes). 1: the
#: first version with IDENT.
LINK_FORMAT_VERSION = 1


class Command(enum.IntEnum):
    SET_TARGETS = 0x01  #: payload: TARGET_CHANNELS x u16 target counts
    START = 0x02        #: start the maneuver to the targets set last; no payload
    READ_STATUS = 0x03  #: no payload; response payload: STATUS_FIELDS as u16 each
    READ_LOG = 0x04     #: payload: u16 block index; response payload: the block's bytes
    CLEAR_FAULTS = 0x05  #: no payload; clears the watchdog's latched faults
    LOAD_GAINS = 0x06   #: payload: u8 gain index, u32 raw value (boards built with runtime gains)
    IDENT = 0x07        #: no payload; response payload: the board's :class:`Ident`


class Result(enum.IntEnum):
    """The one payload byte of a SET_TARGETS, START, CLEAR_FAULTS or LOAD_GAINS response."""
    OK = 0
    FAULT = 1        #: START refused: a watchdog fault is latched (clear it first)
    UNSUPPORTED = 2  #: LOAD_GAINS on a board built without runtime gains
    BAD_ARGUMENT = 3  #: LOAD_GAINS with a gain index the board does not have


class Fault(enum.IntFlag):
    """Bits of the status field ``faults`` (latched by :class:`hdl.io.watchdog.Watchdog`);
    bits 8..15 flag the channels involved (bit 8 + channel)."""
    SENSOR_STALE = 1 << 0   #: no sensor sample arrived for ``max_missed_ticks`` ticks
    SENSOR_RANGE = 1 << 1   #: a sample was outside the valid range
    #: the observer's disturbance estimate z3 beyond its limit: the coil does not move the
    #: slider as the controller expects (open coil, stuck sensor, jammed slider)
    DISTURBANCE = 1 << 2


class Flag(enum.IntFlag):
    """Bits of the status field ``flags``."""
    MOVING = 1 << 0     #: the core's profile is running
    LOGGING = 1 << 1    #: the logger is recording
    LOG_FULL = 1 << 2   #: the logger holds a complete record


#: Payload length every request must have; any other length is a length error.
REQUEST_LENGTH = {
    Command.SET_TARGETS: 2 * TARGET_CHANNELS,
    Command.START: 0,
    Command.READ_STATUS: 0,
    Command.READ_LOG: 2,
    Command.CLEAR_FAULTS: 0,
    Command.LOAD_GAINS: 5,
    Command.IDENT: 0,
}
#: Longest request payload the gateware buffers; a LENGTH byte above it is rejected at once, so a
#: corrupted LENGTH cannot make the parser swallow the following frames.
MAX_REQUEST_PAYLOAD = 8
#: Longest response payload (the LENGTH byte); log blocks are sized to fit it.
MAX_RESPONSE_PAYLOAD = 255

#: Status response: u16 fields in this order.
#: ``faults`` (:class:`Fault` bits), ``flags`` (:class:`Flag` bits), ``log_count`` (entries
#: recorded since the last START), ``sensor_0`` (channel 0's last sample, counts), then the
#: parser's counters (:data:`hdl.io.link.COUNTERS`).
STATUS_FIELDS = ("faults", "flags", "log_count", "sensor_0", "frames_ok", "crc_errors",
                 "length_errors", "unknown_commands", "timeouts", "garbage_bytes", "overruns")
STATUS_LENGTH = 2 * len(STATUS_FIELDS)


def _q_bytes(q):
    return struct.pack(">BbB", int(q.signed), q.int_bits, q.frac_bits)


def _q_of(data, k):
    signed, int_bits, frac_bits = struct.unpack_from(">BbB", data, k)
    return Q(bool(signed), int_bits, frac_bits)


@dataclasses.dataclass(frozen=True)
class Ident:
    """What a board says about itself in its IDENT response: enough for a host to decode its
    log without being told the design, and to refuse a board of another design.

    Payload (big-endian)::

        u8 version | 8 bytes design hash | u8 channels | u32 clock_hz | u32 tick_cycles |
        u8 flags (bit 0: run-time gains) | u8 log channel | u16 log depth |
        u8 n | n x (u8 variable, format) | len(LOG_VARIABLES) x format

    where a format is ``u8 signed | s8 int_bits | u8 frac_bits`` (:class:`gen.fixed.Q`), a
    log field's variable its index in :data:`gen.board.LOG_VARIABLES` with its stored format,
    and the last block the core's formats of every loggable variable (y, ref, z1, z2, z3, u).

    Members
    -------
    version : int
        :data:`LINK_FORMAT_VERSION` of the board.
    design_hash : str
        :func:`gen.design_file.design_hash` of the board's design (16 hex digits).
    channels, clock_hz, tick_cycles, runtime_gains
        The core's channels, the clock, the clock cycles of a control period, whether
        LOAD_GAINS is supported.
    log_channel, log_depth : int
    log_fields : tuple of (str, Q)
        The logged variables and their stored formats, first field in the entry's LSBs.
    formats : tuple of (str, Q)
        The core's format of every variable in :data:`~gen.board.LOG_VARIABLES`.
    """

    version: int
    design_hash: str
    channels: int
    clock_hz: int
    tick_cycles: int
    runtime_gains: bool
    log_channel: int
    log_depth: int
    log_fields: tuple
    formats: tuple

    @property
    def period_s(self):
        """The board's control period."""
        return self.tick_cycles / self.clock_hz

    def encode(self):
        """The IDENT response payload."""
        out = struct.pack(">B8sBIIBBH", self.version, bytes.fromhex(self.design_hash),
                          self.channels, self.clock_hz, self.tick_cycles,
                          int(self.runtime_gains), self.log_channel, self.log_depth)
        out += bytes([len(self.log_fields)])
        for name, q in self.log_fields:
            out += bytes([LOG_VARIABLES.index(name)]) + _q_bytes(q)
        formats = dict(self.formats)
        for name in LOG_VARIABLES:
            out += _q_bytes(formats[name])
        if len(out) > MAX_RESPONSE_PAYLOAD:
            raise ValueError(f"IDENT payload of {len(out)} bytes: allowed at most "
                             f"{MAX_RESPONSE_PAYLOAD}")
        return out

    @classmethod
    def decode(cls, payload):
        """The :class:`Ident` of an IDENT response payload (``ValueError`` if malformed)."""
        data = bytes(payload)
        head = struct.calcsize(">B8sBIIBBH")
        if len(data) < 1:
            raise ValueError("IDENT payload is empty")
        if data[0] != LINK_FORMAT_VERSION:
            raise ValueError(f"the board speaks link format {data[0]}; this host reads "
                             f"version {LINK_FORMAT_VERSION}")
        if len(data) < head + 1:
            raise ValueError(f"IDENT payload of {len(data)} bytes is too short")
        (version, digest, channels, clock_hz, tick_cycles, flags, log_channel,
         log_depth) = struct.unpack_from(">B8sBIIBBH", data)
        n = data[head]
        want = head + 1 + 4 * n + 3 * len(LOG_VARIABLES)
        if len(data) != want:
            raise ValueError(f"IDENT payload of {len(data)} bytes: {n} log fields need {want}")
        k, fields = head + 1, []
        for _ in range(n):
            if data[k] >= len(LOG_VARIABLES):
                raise ValueError(f"IDENT names log variable {data[k]}: allowed 0 to "
                                 f"{len(LOG_VARIABLES) - 1}")
            fields.append((LOG_VARIABLES[data[k]], _q_of(data, k + 1)))
            k += 4
        formats = []
        for name in LOG_VARIABLES:
            formats.append((name, _q_of(data, k)))
            k += 3
        return cls(version, digest.hex(), channels, clock_hz, tick_cycles, bool(flags & 1),
                   log_channel, log_depth, tuple(fields), tuple(formats))

    def differences(self, other):
        """Names of the fields in which ``other`` differs from this one."""
        return [f.name for f in dataclasses.fields(self)
                if getattr(self, f.name) != getattr(other, f.name)]
