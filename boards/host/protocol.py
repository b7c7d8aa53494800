"""Host side of the link: pure-Python encoding and decoding of the frames in
:mod:`hdl.io.link_format` (the same constants and CRC parameters the gateware is built from).

Only ``amaranth.lib.crc``'s software model is used here (``Parameters.compute``); nothing is
simulated.
"""

import dataclasses
import struct

from hdl.io import (
    CRC_PARAMETERS,
    MAX_REQUEST_PAYLOAD,
    REQUEST_LENGTH,
    RESPONSE_FLAG,
    STATUS_FIELDS,
    STATUS_LENGTH,
    SYNC,
    TARGET_CHANNELS,
    Command,
    Ident,
    Result,
)

__all__ = ["Frame", "crc16", "encode_frame", "FrameDecoder", "set_targets", "start",
           "read_status", "read_log", "clear_faults", "load_gains", "ident", "decode_status",
           "decode_result", "decode_log_block", "decode_ident"]


@dataclasses.dataclass(frozen=True)
class Frame:
    command: int
    payload: bytes


def crc16(data):
    """CRC of ``data`` (bytes) with the link's parameters."""
    return CRC_PARAMETERS.compute(bytes(data))


def encode_frame(command, payload=b""):
    """Bytes of one frame: SYNC, command, length, payload, CRC (MSB first)."""
    payload = bytes(payload)
    if not 0 <= command <= 0xFF:
        raise ValueError(f"command must be in range [0, 255], not {command!r}")
    if len(payload) > 255:
        raise ValueError(f"payload length must be in range [0, 255], not {len(payload)}")
    body = bytes([command, len(payload)]) + payload
    return bytes([SYNC]) + body + struct.pack(">H", crc16(body))


def set_targets(*targets_counts):
    """SET_TARGETS request with one u16 target (sensor counts) per channel."""
    if len(targets_counts) != TARGET_CHANNELS:
        raise ValueError(f"set_targets needs {TARGET_CHANNELS} targets, not {len(targets_counts)}")
    for t in targets_counts:
        if not 0 <= t <= 0xFFFF:
            raise ValueError(f"target must be in range [0, 65535], not {t!r}")
    return encode_frame(Command.SET_TARGETS, struct.pack(f">{TARGET_CHANNELS}H", *targets_counts))


def start():
    return encode_frame(Command.START)


def read_status():
    return encode_frame(Command.READ_STATUS)


def read_log(block):
    if not 0 <= block <= 0xFFFF:
        raise ValueError(f"block must be in range [0, 65535], not {block!r}")
    return encode_frame(Command.READ_LOG, struct.pack(">H", block))


def clear_faults():
    return encode_frame(Command.CLEAR_FAULTS)


def load_gains(index, raw_value):
    """LOAD_GAINS request: gain ``index`` (u8) gets the unsigned ``raw_value`` (u32)."""
    if not 0 <= index <= 0xFF:
        raise ValueError(f"index must be in range [0, 255], not {index!r}")
    if not 0 <= raw_value <= 0xFFFF_FFFF:
        raise ValueError(f"raw_value must be in range [0, 4294967295], not {raw_value!r}")
    return encode_frame(Command.LOAD_GAINS, struct.pack(">BI", index, raw_value))


def ident():
    """IDENT request: the board answers with its :class:`~hdl.io.link_format.Ident`."""
    return encode_frame(Command.IDENT)


def decode_ident(frame):
    """The :class:`~hdl.io.link_format.Ident` of an IDENT response frame (``ValueError`` if it
    is not one, or of a link format this host does not read)."""
    if frame.command != Command.IDENT | RESPONSE_FLAG:
        raise ValueError(f"not an IDENT response: {frame!r}")
    return Ident.decode(frame.payload)


def decode_result(frame, command):
    """The :class:`~hdl.io.link_format.Result` of a one-byte response to ``command``."""
    if frame.command != command | RESPONSE_FLAG or len(frame.payload) != 1:
        raise ValueError(f"not a result response to {Command(command).name}: {frame!r}")
    return Result(frame.payload[0])


def decode_log_block(frame):
    """Payload bytes of a READ_LOG response (decode them with
    :meth:`hdl.io.logger.LogLayout.decode`)."""
    if frame.command != Command.READ_LOG | RESPONSE_FLAG:
        raise ValueError(f"not a log response: {frame!r}")
    return frame.payload


def decode_status(frame):
    """Dict of :data:`STATUS_FIELDS` from a READ_STATUS response frame."""
    if frame.command != Command.READ_STATUS | RESPONSE_FLAG or len(frame.payload) != STATUS_LENGTH:
        raise ValueError(f"not a status response: {frame!r}")
    return dict(zip(STATUS_FIELDS, struct.unpack(f">{len(STATUS_FIELDS)}H", frame.payload)))


class FrameDecoder:
    """Incremental frame decoder with the gateware's rules and error counters.

    Parameters
    ----------
    max_payload : int
        Largest accepted payload. Requests use :data:`MAX_REQUEST_PAYLOAD`; to decode responses
        (e.g. log blocks) pass 255.
    requests : bool
        If true, also apply the request rules (known command, exact length), as the gateware
        parser does.

    ``feed(data)`` returns the frames completed by ``data``; ``timeout()`` drops a partial frame
    (call it when the line has been idle for the inter-byte timeout).
    """

    def __init__(self, *, max_payload=MAX_REQUEST_PAYLOAD, requests=True):
        self.max_payload = max_payload
        self.requests = requests
        self.counters = dict.fromkeys(("frames_ok", "crc_errors", "length_errors",
                                       "unknown_commands", "timeouts", "garbage_bytes"), 0)
        self._buf = None

    def timeout(self):
        if self._buf is not None:
            self.counters["timeouts"] += 1
            self._buf = None

    def feed(self, data):
        frames = []
        for byte in bytes(data):
            if self._buf is None:
                if byte == SYNC:
                    self._buf = bytearray()
                else:
                    self.counters["garbage_bytes"] += 1
                continue
            self._buf.append(byte)
            if len(self._buf) == 2 and self._buf[1] > self.max_payload:
                self.counters["length_errors"] += 1
                self._buf = None
                continue
            if len(self._buf) >= 2 and len(self._buf) == self._buf[1] + 4:
                frame = self._check(bytes(self._buf))
                self._buf = None
                if frame is not None:
                    frames.append(frame)
        return frames

    def _check(self, raw):
        body, (received,) = raw[:-2], struct.unpack(">H", raw[-2:])
        if crc16(body) != received:
            self.counters["crc_errors"] += 1
            return None
        command, payload = body[0], body[2:]
        if self.requests:
            if command not in set(int(c) for c in Command):
                self.counters["unknown_commands"] += 1
                return None
            if len(payload) != REQUEST_LENGTH[Command(command)]:
                self.counters["length_errors"] += 1
                return None
        self.counters["frames_ok"] += 1
        return Frame(command, payload)
