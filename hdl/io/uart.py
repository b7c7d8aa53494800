"""UART 8N1 transmitter and receiver (one start bit, 8 data bits LSB first, no parity, one stop
bit).

The bit period is an integer number of clock cycles, ``round(clk_freq_hz / baud)``; a baud rate
that this integer divider cannot reach within :data:`MAX_BAUD_ERROR` (2 %) is rejected, since the
receiver samples mid-bit and 10 bits of accumulated error must stay well inside half a bit.
"""

from amaranth import Module, Signal
from amaranth.lib import stream, wiring
from amaranth.lib.cdc import FFSynchronizer
from amaranth.lib.wiring import In, Out

from gen.checks import check_real
from hdl._validating import validating

__all__ = ["MAX_BAUD_ERROR", "baud_divider", "UARTTx", "UARTRx"]

#: Largest relative error between the requested and the generated baud rate.
MAX_BAUD_ERROR = 0.02


def baud_divider(clk_freq_hz, baud):
    """Clock cycles per bit for ``baud`` at ``clk_freq_hz``.

    Raises
    ------
    TypeError
        If either argument is not a real number.
    ValueError
        If ``baud`` is not positive, the divider is below 4 (too few cycles to find mid-bit),
        or the generated rate is off by more than :data:`MAX_BAUD_ERROR`.
    """
    check_real("clk_freq_hz", clk_freq_hz, 0, low_open=True)
    check_real("baud", baud, 0, low_open=True)
    divider = round(clk_freq_hz / baud)
    if divider < 4:
        raise ValueError(f"baud {baud!r} needs a divider of {divider} at clk_freq_hz "
                         f"{clk_freq_hz!r}; allowed baud <= clk_freq_hz / 4 = {clk_freq_hz / 4:g}")
    error = abs(clk_freq_hz / divider - baud) / baud
    if error > MAX_BAUD_ERROR:
        raise ValueError(f"baud {baud!r} is not reachable from clk_freq_hz {clk_freq_hz!r}: "
                         f"divider {divider} gives {clk_freq_hz / divider:g} baud, error "
                         f"{error:.2%}; allowed error <= {MAX_BAUD_ERROR:.0%}")
    return divider


class UARTTx(wiring.Component):
    """UART 8N1 transmitter.

    Parameters
    ----------
    clk_freq_hz : float
        Frequency of the ``sync`` domain.
    baud : float
        Bit rate; see :func:`baud_divider` for the allowed values.

    Members
    -------
    data : In(stream.Signature(8))
        Bytes to send. A byte is taken when ``valid`` and ``ready``; ``ready`` is high while idle.
    tx : Out(1)
        Serial output, idle high.
    """

    def __init__(self, *, clk_freq_hz, baud):
        with validating(self):
            self._divider = baud_divider(clk_freq_hz, baud)
        self._clk_freq_hz = clk_freq_hz
        super().__init__({"data": In(stream.Signature(8)), "tx": Out(1, init=1)})

    @property
    def divider(self):
        """Clock cycles per bit."""
        return self._divider

    @property
    def baud(self):
        """Generated bit rate (may differ from the requested one by up to 2 %)."""
        return self._clk_freq_hz / self._divider

    def elaborate(self, platform):
        m = Module()
        # Start bit, 8 data bits LSB first, stop bit; shifting out of bit 0.
        shreg = Signal(10, init=0x3FF)
        bits_left = Signal(range(11))
        timer = Signal(range(self._divider))

        # Ready already in the last cycle of the stop bit, so back-to-back frames have no gap.
        m.d.comb += [
            self.tx.eq(shreg[0]),
            self.data.ready.eq((bits_left == 0) | ((bits_left == 1) & (timer == 0))),
        ]
        with m.If(self.data.valid & self.data.ready):
            m.d.sync += [shreg.eq((1 << 9) | (self.data.payload << 1)),
                         bits_left.eq(10), timer.eq(self._divider - 1)]
        with m.Elif(bits_left != 0):
            with m.If(timer == 0):
                m.d.sync += [shreg.eq((1 << 9) | (shreg >> 1)), bits_left.eq(bits_left - 1),
                             timer.eq(self._divider - 1)]
            with m.Else():
                m.d.sync += timer.eq(timer - 1)
        return m


class UARTRx(wiring.Component):
    """UART 8N1 receiver with start-bit validation and framing-error detection.

    A falling edge starts a frame; the line is sampled again half a bit later and a frame whose
    start bit is no longer low is treated as a glitch and ignored. Data bits are sampled in the
    middle of each bit. If the stop bit is low the byte is discarded, ``framing_error`` pulses,
    and the receiver waits for the line to return high (a break does not produce a byte stream).

    Parameters
    ----------
    clk_freq_hz : float
        Frequency of the ``sync`` domain.
    baud : float
        Bit rate; see :func:`baud_divider`.

    Members
    -------
    rx : In(1)
        Serial input, idle high; synchronised internally (2 flip-flops).
    data : Out(stream.Signature(8))
        Received bytes. ``valid`` stays high until ``ready``; a UART cannot be stalled, so a byte
        arriving while the previous one is still pending replaces it and ``overrun`` pulses.
    framing_error : Out(1)
        One-cycle pulse for every frame with a low stop bit.
    overrun : Out(1)
        One-cycle pulse for every byte that replaced an unaccepted one.
    """

    def __init__(self, *, clk_freq_hz, baud):
        with validating(self):
            self._divider = baud_divider(clk_freq_hz, baud)
        self._clk_freq_hz = clk_freq_hz
        super().__init__({
            "rx": In(1, init=1),
            "data": Out(stream.Signature(8)),
            "framing_error": Out(1),
            "overrun": Out(1),
        })

    @property
    def divider(self):
        """Clock cycles per bit."""
        return self._divider

    @property
    def baud(self):
        """Generated bit rate."""
        return self._clk_freq_hz / self._divider

    def elaborate(self, platform):
        m = Module()
        rx = Signal(init=1)
        m.submodules.sync = FFSynchronizer(self.rx, rx, init=1)

        timer = Signal(range(self._divider))
        bit = Signal(range(8))
        shreg = Signal(8)

        with m.If(self.data.valid & self.data.ready):
            m.d.sync += self.data.valid.eq(0)

        with m.FSM():
            with m.State("IDLE"):
                with m.If(~rx):
                    # Half a bit to the middle of the start bit.
                    m.d.sync += timer.eq(self._divider // 2 - 1)
                    m.next = "START"
            with m.State("START"):
                with m.If(timer != 0):
                    m.d.sync += timer.eq(timer - 1)
                with m.Elif(rx):
                    m.next = "IDLE"  # shorter than half a bit: noise, not a start bit
                with m.Else():
                    m.d.sync += [timer.eq(self._divider - 1), bit.eq(0)]
                    m.next = "DATA"
            with m.State("DATA"):
                with m.If(timer != 0):
                    m.d.sync += timer.eq(timer - 1)
                with m.Else():
                    m.d.sync += [shreg.eq((rx << 7) | (shreg >> 1)), timer.eq(self._divider - 1),
                                 bit.eq(bit + 1)]
                    with m.If(bit == 7):
                        m.next = "STOP"
            with m.State("STOP"):
                with m.If(timer != 0):
                    m.d.sync += timer.eq(timer - 1)
                with m.Elif(rx):
                    m.d.sync += [self.data.payload.eq(shreg), self.data.valid.eq(1)]
                    m.d.comb += self.overrun.eq(self.data.valid & ~self.data.ready)
                    m.next = "IDLE"
                with m.Else():
                    m.d.comb += self.framing_error.eq(1)
                    m.next = "BREAK"
            with m.State("BREAK"):
                with m.If(rx):
                    m.next = "IDLE"
        return m
