"""Request dispatcher: turns the parser's valid requests into actions and exactly one response.

=============  ====================================  =========================================
request        action                                response payload
=============  ====================================  =========================================
SET_TARGETS    latch the targets (channels beyond    :class:`~hdl.io.link_format.Result` OK
               the board's are ignored)
START          pulse ``start`` (core start + logger  OK, or FAULT (and nothing happens) while
               arm) with the latched targets         ``safe`` is high
READ_STATUS    snapshot of the status inputs         :data:`~hdl.io.link_format.STATUS_FIELDS`
READ_LOG n     read entries ``n*E .. n*E+E-1``       those entries, ``entry_bytes`` each, big
               (``E = block_entries``) from the      endian; fewer in the last block, none past
               logger                                ``depth``
CLEAR_FAULTS   pulse ``clear_faults``                OK
LOAD_GAINS     write gain ``index`` (``gain_write``  OK; BAD_ARGUMENT for an index >=
               strobe) if the board has gains        ``gain_count``; UNSUPPORTED if it has none
IDENT          none                                  the constant ``ident`` bytes (the board's
                                                     :class:`~hdl.io.link_format.Ident`)
=============  ====================================  =========================================

Requests are taken one at a time: the next one waits (``request.ready`` low) until the previous
response has been handed to the framer, so a host that waits for each response never overruns
the parser; one that does not gets ``overruns`` counted by the parser.
"""

from amaranth import Array, Cat, Const, Module, Signal
from amaranth.lib import data, stream, wiring
from amaranth.lib.wiring import In, Out

from gen.checks import check_int
from hdl._validating import validating

from . import link_format as fmt
from .link import HeaderLayout, RequestLayout
from .logger import LogLayout

__all__ = ["Dispatcher"]


class Dispatcher(wiring.Component):
    """Execute requests and produce their responses.

    Parameters
    ----------
    channels : int
        Board channels, 1 to :data:`~hdl.io.link_format.TARGET_CHANNELS`.
    layout : LogLayout
        The logger's entry format (entry bytes, block size, depth).
    gain_count : int
        Number of run-time gain registers behind ``gain_write`` (0: LOAD_GAINS is
        UNSUPPORTED), 0 to 255.
    max_payload : int
        The parser's request payload buffer (its ``max_payload``).
    ident : bytes
        The IDENT response payload (1 to 255 bytes, a constant of the build); default the
        link format version alone.

    Members
    -------
    request : In(stream.Signature(RequestLayout(max_payload)))
    header : Out(stream.Signature(HeaderLayout)); payload : Out(stream.Signature(8))
        To :class:`~hdl.io.link.ResponseFramer`.
    targets : Out(data.ArrayLayout(16, channels))
        Targets set by the last SET_TARGETS (sensor counts).
    start, clear_faults : Out(1)
        One-cycle action strobes.
    safe : In(1)
        Watchdog fault latched: START is refused.
    faults, flags, log_count, sensor_0, <parser counters> : In(16)
        Status sources, sampled when READ_STATUS is taken.
    log_addr : Out(range(depth)); log_read : Out(1); log_data : In(layout.width)
        The logger's read port: ``log_data`` is the entry at ``log_addr`` one cycle after a
        cycle with ``log_read`` high, and holds it until the next such cycle (a block RAM's
        read enable: the dispatcher sends an entry's bytes straight from the RAM's output
        register, so a logger write in the meantime cannot change an entry half sent).
    gain_write : Out(1); gain_index : Out(8); gain_value : Out(32)
        Run-time gain write strobe and its operands.
    """

    def __init__(self, *, channels=1, layout, gain_count=0, gain_bits=32,
                 max_payload=fmt.MAX_REQUEST_PAYLOAD, ident=bytes([fmt.LINK_FORMAT_VERSION])):
        with validating(self):
            check_int("channels", channels, 1, fmt.TARGET_CHANNELS)
            if not isinstance(layout, LogLayout):
                raise TypeError(f"layout must be a LogLayout, not {layout!r}")
            check_int("gain_count", gain_count, 0, 255)
            check_int("gain_bits", gain_bits, 1, 32)
            check_int("max_payload", max_payload, max(fmt.REQUEST_LENGTH.values()), 32)
            if not isinstance(ident, (bytes, bytearray)):
                raise TypeError(f"ident must be bytes, not {ident!r}")
            check_int("len(ident)", len(ident), 1, fmt.MAX_RESPONSE_PAYLOAD)
        self._ident = bytes(ident)
        self._channels = channels
        self._layout = layout
        self._gain_count = gain_count
        self._gain_bits = gain_bits
        self._max_payload = max_payload
        status_inputs = {name: In(16) for name in fmt.STATUS_FIELDS}
        super().__init__({
            "request": In(stream.Signature(RequestLayout(max_payload))),
            "header": Out(stream.Signature(HeaderLayout)),
            "payload": Out(stream.Signature(8)),
            "targets": Out(data.ArrayLayout(16, channels)),
            "start": Out(1),
            "clear_faults": Out(1),
            "safe": In(1),
            **status_inputs,
            "log_addr": Out(range(layout.depth)),
            "log_read": Out(1),
            "log_data": In(layout.width),
            "gain_write": Out(1),
            "gain_index": Out(8),
            "gain_value": Out(32),
        })

    channels = property(lambda self: self._channels)
    layout = property(lambda self: self._layout)
    gain_count = property(lambda self: self._gain_count)
    ident = property(lambda self: self._ident)

    def elaborate(self, platform):
        m = Module()
        lay = self._layout
        req = self.request.payload
        body = req.payload
        C = fmt.Command

        command = Signal(8)
        length = Signal(8)
        result = Signal(8)
        # The READ_STATUS snapshot, a shift register of bytes: the byte to send is always byte
        # 0. (Sending from a held copy through a multiplexer costs a 22-to-1 multiplexer per
        # bit on top of the copy, where the shift register costs one 2-to-1 choice per bit;
        # the load and shift strobes are single signals so that the choice is one LUT.) No
        # reset: it is written before it is read.
        status = Signal(8 * fmt.STATUS_LENGTH, reset_less=True)          # byte k at k * 8
        status_load, status_shift = Signal(), Signal()
        sent = Signal(range(max(fmt.STATUS_LENGTH, len(self._ident))))
        entry = Signal(range(lay.depth + 1))      # log entry being read
        left = Signal(range(lay.block_entries + 1))   # entries of the block still to send
        # Byte k of an entry (big-endian) is bits (entry_bytes - 1 - k) * 8 of the padded word;
        # counted down, the index is that bit position / 8.
        log_word = Cat(self.log_data, Const(0, lay.entry_bytes * 8 - lay.width))
        byte_index = Signal(range(lay.entry_bytes))
        # READ_LOG block n starts at entry n * E; only n < blocks has entries, so the product
        # needs the bits of blocks - 1, not the request's 16. The last block is short unless E
        # divides the depth; every figure here is a constant of the layout.
        E = lay.block_entries
        block_bits = max(1, (lay.blocks - 1).bit_length())
        tail = lay.depth - (lay.blocks - 1) * E      # entries in the last block

        def u16(i):
            return Cat(body[i + 1], body[i])

        m.d.sync += [self.start.eq(0), self.clear_faults.eq(0), self.gain_write.eq(0)]
        m.d.comb += [self.header.payload.command.eq(command | fmt.RESPONSE_FLAG),
                     self.header.payload.length.eq(length)]

        with m.FSM() as fsm:
            with m.State("IDLE"):
                with m.If(self.request.valid):
                    m.d.sync += [command.eq(req.command), result.eq(fmt.Result.OK),
                                 length.eq(1), sent.eq(0)]
                    m.next = "HEADER"
                    with m.Switch(req.command):
                        with m.Case(C.SET_TARGETS):
                            for i in range(self._channels):
                                m.d.sync += self.targets[i].eq(u16(2 * i))
                        with m.Case(C.START):
                            with m.If(self.safe):
                                m.d.sync += result.eq(fmt.Result.FAULT)
                            with m.Else():
                                m.d.sync += self.start.eq(1)
                        with m.Case(C.CLEAR_FAULTS):
                            m.d.sync += self.clear_faults.eq(1)
                        with m.Case(C.LOAD_GAINS):
                            index = body[0]
                            if self._gain_count == 0:
                                m.d.sync += result.eq(fmt.Result.UNSUPPORTED)
                            else:
                                value = Cat(body[4], body[3], body[2], body[1])
                                # a value wider than the gain register is refused, not truncated
                                with m.If((index >= self._gain_count)
                                          | (value[self._gain_bits:] != 0)):
                                    m.d.sync += result.eq(fmt.Result.BAD_ARGUMENT)
                                with m.Else():
                                    m.d.sync += [self.gain_write.eq(1), self.gain_index.eq(index),
                                                 self.gain_value.eq(Cat(body[4], body[3],
                                                                        body[2], body[1]))]
                        with m.Case(C.READ_STATUS):
                            m.d.sync += length.eq(fmt.STATUS_LENGTH)
                        with m.Case(C.IDENT):
                            m.d.sync += length.eq(len(self._ident))
                        with m.Case(C.READ_LOG):
                            block = u16(0)
                            with m.If(block >= lay.blocks):
                                m.d.sync += [length.eq(0), left.eq(0)]
                            with m.Elif(block == lay.blocks - 1):
                                m.d.sync += [length.eq(tail * lay.entry_bytes), left.eq(tail),
                                             entry.eq((lay.blocks - 1) * E)]
                            with m.Else():
                                m.d.sync += [length.eq(E * lay.entry_bytes), left.eq(E),
                                             entry.eq(block[:block_bits] * E)]
            with m.State("HEADER"):
                m.d.comb += self.header.valid.eq(1)
                with m.If(self.header.ready):
                    with m.If(command == C.READ_STATUS):
                        m.next = "STATUS"
                    with m.Elif(command == C.READ_LOG):
                        m.next = "LOG_ADDR"
                    with m.Elif(command == C.IDENT):
                        m.next = "IDENT"
                    with m.Else():
                        m.next = "RESULT"
            with m.State("RESULT"):
                m.d.comb += [self.payload.payload.eq(result), self.payload.valid.eq(1)]
                with m.If(self.payload.ready):
                    m.next = "IDLE"
            with m.State("STATUS"):
                m.d.comb += [self.payload.payload.eq(status[:8]), self.payload.valid.eq(1)]
                with m.If(self.payload.ready):
                    m.d.sync += sent.eq(sent + 1)
                    with m.If(sent == fmt.STATUS_LENGTH - 1):
                        m.next = "IDLE"
            with m.State("IDENT"):
                # a constant table (a small ROM in LUTs), indexed by the bytes sent
                table = Array(Const(b, 8) for b in self._ident)
                m.d.comb += [self.payload.payload.eq(table[sent]), self.payload.valid.eq(1)]
                with m.If(self.payload.ready):
                    m.d.sync += sent.eq(sent + 1)
                    with m.If(sent == len(self._ident) - 1):
                        m.next = "IDLE"
            with m.State("LOG_ADDR"):
                m.d.comb += [self.log_addr.eq(entry), self.log_read.eq(left != 0)]
                with m.If(left == 0):
                    m.next = "IDLE"
                with m.Else():
                    m.d.sync += [byte_index.eq(lay.entry_bytes - 1), entry.eq(entry + 1),
                                 left.eq(left - 1)]
                    m.next = "LOG_SEND"
            with m.State("LOG_SEND"):
                # the RAM's output register holds the entry read in LOG_ADDR
                m.d.comb += [self.payload.payload.eq(log_word.word_select(byte_index, 8)),
                             self.payload.valid.eq(1)]
                with m.If(self.payload.ready):
                    m.d.sync += byte_index.eq(byte_index - 1)
                    with m.If(byte_index == 0):
                        m.next = "LOG_ADDR"
        # (as expressions of the state outside the FSM, for the reason given below)
        m.d.comb += [status_load.eq(fsm.ongoing("IDLE") & self.request.valid
                                    & (req.command == C.READ_STATUS)),
                     status_shift.eq(fsm.ongoing("STATUS") & self.payload.ready)]
        with m.If(status_load):
            m.d.sync += status.eq(Cat(*(Cat(getattr(self, name)[8:16], getattr(self, name)[0:8])
                                        for name in fmt.STATUS_FIELDS)))
        with m.Elif(status_shift):
            m.d.sync += status.eq(status >> 8)
        # Outside the FSM on purpose: a combinational signal set only inside an FSM state is
        # emitted in an ``always @*`` block whose only input is the state register, and Icarus
        # 11 does not run such a block at time 0, so ``ready`` stayed X until the first state
        # change and the parser never saw its first request taken (measured: a duplicated
        # response). As an expression of the state it becomes a continuous assignment.
        m.d.comb += self.request.ready.eq(fsm.ongoing("IDLE"))
        return m
