"""Gateware side of the host link: a frame parser (UART RX bytes in, decoded requests out) and a
response framer (header + payload bytes in, UART TX bytes out). The format is in
:mod:`hdl.io.link_format`.

Bad frames are dropped, counted and never acted on:

* a byte other than SYNC while hunting for a frame: ``garbage_bytes``;
* LENGTH above ``max_payload``, or a valid frame whose LENGTH differs from the command's:
  ``length_errors``;
* a CRC mismatch: ``crc_errors``;
* a valid frame with an unknown command: ``unknown_commands``;
* no byte for ``timeout_cycles`` inside a frame (truncated frame): ``timeouts``;
* a frame completed while the previous one was still not accepted: ``overruns``.

Every counter saturates at ``2**16 - 1`` instead of wrapping.

After any of these the parser hunts for the next SYNC, so the link recovers by itself. A SYNC
value inside garbage starts a false frame that can swallow bytes of the next frame until the CRC
check or the timeout ends it; the host should therefore leave a gap of at least the timeout
before retrying after an unanswered request.
"""

from amaranth import Module, Signal
from amaranth.lib import data, stream, wiring
from amaranth.lib.wiring import In, Out

from gen.checks import check_int
from hdl._validating import validating

from . import link_format as fmt

__all__ = ["RequestLayout", "HeaderLayout", "FrameParser", "ResponseFramer", "COUNTERS"]

#: Names of the parser's error/traffic counters, all ``Out(16)`` and saturating: each stops at
#: ``2**16 - 1`` instead of wrapping to 0, so a reading never understates the traffic (proved
#: in :mod:`hdl.io.link_formal`).
COUNTERS = ("frames_ok", "crc_errors", "length_errors", "unknown_commands", "timeouts",
            "garbage_bytes", "overruns")


def RequestLayout(max_payload):
    """Layout of a decoded request: command, payload length and payload bytes."""
    return data.StructLayout({
        "command": 8,
        "length": 8,
        "payload": data.ArrayLayout(8, max_payload),
    })


#: Layout of a response header: the response's command byte and payload length.
HeaderLayout = data.StructLayout({"command": 8, "length": 8})


class FrameParser(wiring.Component):
    """Parse request frames from a byte stream.

    Parameters
    ----------
    timeout_cycles : int
        Inter-byte timeout inside a frame, in clock cycles (16 to 2**24). Use a few byte times,
        e.g. 1 ms = 50 000 cycles at 50 MHz for 115 200 baud.
    max_payload : int
        Payload bytes buffered (1 to 32); default :data:`~hdl.io.link_format.MAX_REQUEST_PAYLOAD`.

    Members
    -------
    rx : In(stream.Signature(8))
        Received bytes; ``ready`` is always high (a UART cannot wait).
    request : Out(stream.Signature(RequestLayout(max_payload)))
        Valid requests (known command, right length, good CRC); held until ``ready``.
    <counter> : Out(16)
        One per name of :data:`COUNTERS` (frames_ok, crc_errors, length_errors,
        unknown_commands, timeouts, garbage_bytes, overruns), see the module docstring; each
        saturates at ``2**16 - 1`` (never wraps).
    """

    def __init__(self, *, timeout_cycles, max_payload=fmt.MAX_REQUEST_PAYLOAD):
        with validating(self):
            check_int("timeout_cycles", timeout_cycles, 16, 2 ** 24)
            check_int("max_payload", max_payload, max(fmt.REQUEST_LENGTH.values()), 32)
        self._timeout_cycles = timeout_cycles
        self._max_payload = max_payload
        super().__init__({
            "rx": In(stream.Signature(8)),
            "request": Out(stream.Signature(RequestLayout(max_payload))),
            **{name: Out(16) for name in COUNTERS},
        })

    @property
    def timeout_cycles(self):
        return self._timeout_cycles

    @property
    def max_payload(self):
        return self._max_payload

    def elaborate(self, platform):
        m = Module()
        m.submodules.crc = crc = fmt.CRC_PARAMETERS.create()

        byte = self.rx.payload
        got = self.rx.valid
        m.d.comb += self.rx.ready.eq(1)

        command = Signal(8)
        length = Signal(8)
        index = Signal(range(self._max_payload + 1))
        buffer = Signal(data.ArrayLayout(8, self._max_payload))
        idle = Signal(range(self._timeout_cycles + 1))
        in_frame = Signal()
        timed_out = Signal()
        m.d.comb += timed_out.eq(in_frame & ~got & (idle == self._timeout_cycles - 1))

        def count(name):
            # Saturate: a wrapped counter would read as "few errors" after 65 536 of them.
            counter = getattr(self, name)
            with m.If(counter != 2 ** len(counter) - 1):
                m.d.sync += counter.eq(counter + 1)

        with m.If(self.request.valid & self.request.ready):
            m.d.sync += self.request.valid.eq(0)

        m.d.comb += [crc.data.eq(byte), crc.valid.eq(0), crc.start.eq(0)]

        with m.FSM() as fsm:
            with m.State("HUNT"):
                with m.If(got):
                    with m.If(byte == fmt.SYNC):
                        m.next = "COMMAND"
                    with m.Else():
                        count("garbage_bytes")
            with m.State("COMMAND"):
                with m.If(timed_out):
                    count("timeouts")
                    m.next = "HUNT"
                with m.If(got):
                    m.d.comb += [crc.start.eq(1), crc.valid.eq(1)]
                    m.d.sync += command.eq(byte)
                    m.next = "LENGTH"
            with m.State("LENGTH"):
                with m.If(timed_out):
                    count("timeouts")
                    m.next = "HUNT"
                with m.If(got):
                    m.d.comb += crc.valid.eq(1)
                    m.d.sync += [length.eq(byte), index.eq(0)]
                    with m.If(byte > self._max_payload):
                        count("length_errors")
                        m.next = "HUNT"
                    with m.Elif(byte == 0):
                        m.next = "CRC_HI"
                    with m.Else():
                        m.next = "PAYLOAD"
            with m.State("PAYLOAD"):
                with m.If(timed_out):
                    count("timeouts")
                    m.next = "HUNT"
                with m.If(got):
                    m.d.comb += crc.valid.eq(1)
                    m.d.sync += [buffer[index].eq(byte), index.eq(index + 1)]
                    with m.If(index + 1 == length):
                        m.next = "CRC_HI"
            with m.State("CRC_HI"):
                with m.If(timed_out):
                    count("timeouts")
                    m.next = "HUNT"
                with m.If(got):
                    m.d.comb += crc.valid.eq(1)
                    m.next = "CRC_LO"
            with m.State("CRC_LO"):
                with m.If(timed_out):
                    count("timeouts")
                    m.next = "HUNT"
                with m.If(got):
                    m.d.comb += crc.valid.eq(1)
                    m.next = "CHECK"
            with m.State("CHECK"):
                # One cycle after the last byte: the CRC register now holds the residue.
                known = Signal()
                right_length = Signal()
                m.d.comb += [known.eq(0), right_length.eq(0)]
                with m.Switch(command):
                    for cmd, expected in fmt.REQUEST_LENGTH.items():
                        with m.Case(int(cmd)):
                            m.d.comb += [known.eq(1), right_length.eq(length == expected)]
                with m.If(~crc.match_detected):
                    count("crc_errors")
                with m.Elif(~known):
                    count("unknown_commands")
                with m.Elif(~right_length):
                    count("length_errors")
                with m.Else():
                    count("frames_ok")
                    with m.If(self.request.valid & ~self.request.ready):
                        count("overruns")
                    m.d.sync += [
                        self.request.payload.command.eq(command),
                        self.request.payload.length.eq(length),
                        self.request.payload.payload.eq(buffer),
                        self.request.valid.eq(1),
                    ]
                m.next = "HUNT"

        # Inter-byte timeout inside a frame: a truncated frame is dropped, not completed by the
        # first bytes of the next one.
        m.d.comb += in_frame.eq(~fsm.ongoing("HUNT") & ~fsm.ongoing("CHECK"))
        with m.If(~in_frame | got | timed_out):
            m.d.sync += idle.eq(0)
        with m.Else():
            m.d.sync += idle.eq(idle + 1)
        return m


class ResponseFramer(wiring.Component):
    """Wrap a response payload into a frame for the UART transmitter.

    A header (command, length) is taken on ``header``; the framer then sends SYNC, command,
    length, ``length`` bytes pulled from ``payload`` and the CRC.

    Members
    -------
    header : In(stream.Signature(HeaderLayout))
        Response command byte (the request's with :data:`~hdl.io.link_format.RESPONSE_FLAG`)
        and payload length. ``ready`` while no frame is being sent.
    payload : In(stream.Signature(8))
        Payload bytes; exactly ``length`` are consumed per frame.
    tx : Out(stream.Signature(8))
        Frame bytes to the UART transmitter.
    busy : Out(1)
        High while a frame is being sent.
    """

    def __init__(self):
        super().__init__({
            "header": In(stream.Signature(HeaderLayout)),
            "payload": In(stream.Signature(8)),
            "tx": Out(stream.Signature(8)),
            "busy": Out(1),
        })

    def elaborate(self, platform):
        m = Module()
        m.submodules.crc = crc = fmt.CRC_PARAMETERS.create()
        command = Signal(8)
        length = Signal(8)
        sent = Signal(8)
        sending = self.tx.valid & self.tx.ready
        m.d.comb += [crc.data.eq(self.tx.payload), crc.valid.eq(0), crc.start.eq(0)]

        with m.FSM() as fsm:
            with m.State("IDLE"):
                m.d.comb += self.header.ready.eq(1)
                with m.If(self.header.valid):
                    m.d.sync += [command.eq(self.header.payload.command),
                                 length.eq(self.header.payload.length), sent.eq(0)]
                    m.next = "SYNC"
            with m.State("SYNC"):
                m.d.comb += [self.tx.payload.eq(fmt.SYNC), self.tx.valid.eq(1)]
                with m.If(sending):
                    m.next = "COMMAND"
            with m.State("COMMAND"):
                m.d.comb += [self.tx.payload.eq(command), self.tx.valid.eq(1)]
                with m.If(sending):
                    m.d.comb += [crc.start.eq(1), crc.valid.eq(1)]
                    m.next = "LENGTH"
            with m.State("LENGTH"):
                m.d.comb += [self.tx.payload.eq(length), self.tx.valid.eq(1)]
                with m.If(sending):
                    m.d.comb += crc.valid.eq(1)
                    m.next = "PAYLOAD"
            with m.State("PAYLOAD"):
                with m.If(sent == length):
                    m.next = "CRC_HI"
                with m.Else():
                    m.d.comb += [self.tx.payload.eq(self.payload.payload),
                                 self.tx.valid.eq(self.payload.valid),
                                 self.payload.ready.eq(self.tx.ready)]
                    with m.If(sending):
                        m.d.comb += crc.valid.eq(1)
                        m.d.sync += sent.eq(sent + 1)
            with m.State("CRC_HI"):
                m.d.comb += [self.tx.payload.eq(crc.crc[8:16]), self.tx.valid.eq(1)]
                with m.If(sending):
                    m.next = "CRC_LO"
            with m.State("CRC_LO"):
                m.d.comb += [self.tx.payload.eq(crc.crc[0:8]), self.tx.valid.eq(1)]
                with m.If(sending):
                    m.next = "IDLE"
        m.d.comb += self.busy.eq(~fsm.ongoing("IDLE"))
        return m
