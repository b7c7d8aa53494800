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
status fields, READ_LOG with a block of log entries, every other command with one
:class:`Result` byte.
"""

import enum

from amaranth.lib import crc

__all__ = ["SYNC", "CRC_PARAMETERS", "RESPONSE_FLAG", "Command", "Result", "REQUEST_LENGTH",
           "MAX_REQUEST_PAYLOAD", "MAX_RESPONSE_PAYLOAD", "STATUS_FIELDS", "STATUS_LENGTH",
           "TARGET_CHANNELS", "Fault", "Flag"]

SYNC = 0xA5
#: One parameter set drives both ``compute()`` on the host and ``create()`` in the gateware.
CRC_PARAMETERS = crc.catalog.CRC16_IBM_3740(data_width=8)
RESPONSE_FLAG = 0x80
TARGET_CHANNELS = 3


class Command(enum.IntEnum):
    SET_TARGETS = 0x01  #: payload: TARGET_CHANNELS x u16 target counts
    START = 0x02        #: start the maneuver to the targets set last; no payload
    READ_STATUS = 0x03  #: no payload; response payload: STATUS_FIELDS as u16 each
    READ_LOG = 0x04     #: payload: u16 block index; response payload: the block's bytes
    CLEAR_FAULTS = 0x05  #: no payload; clears the watchdog's latched faults
    LOAD_GAINS = 0x06   #: payload: u8 gain index, u32 raw value (boards built with runtime gains)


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
