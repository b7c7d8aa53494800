"""The board design on the DE0-Nano's pins: :class:`De0NanoTop` wraps :class:`hdl.board.BoardTop`
(the whole design with plain pins, what a simulator drives) in the platform's I/O buffers for
``platform.build``. The simulation tests run :class:`hdl.board.BoardTop` itself: the platform's
top adds Intel I/O buffers that no open simulator models.
"""

from amaranth import Module
from amaranth.lib import io, wiring

from hdl.board import LED_BITS, BoardTop

__all__ = ["De0NanoTop", "LED_BITS", "buffer", "wire_uart", "wire_adc"]


def buffer(m, name, direction, port):
    """An I/O buffer (the platform's primitive) on ``port``, added to ``m`` as ``name``."""
    m.submodules[name] = buf = io.Buffer(direction, port)
    return buf


def wire_uart(m, platform, board):
    """The platform's ``uart 0`` to the board design's UART pins."""
    uart = platform.request("uart", 0, dir="-")
    rx, tx = buffer(m, "uart_rx_buf", "i", uart.rx), buffer(m, "uart_tx_buf", "o", uart.tx)
    m.d.comb += [board.uart_rx.eq(rx.i), tx.o.eq(board.uart_tx)]


def wire_adc(m, board, spi):
    """A requested SPI ADC resource's CS, SCLK and CIPO to the board design's ADC pins."""
    cs, clk = buffer(m, "adc_cs_buf", "o", spi.cs), buffer(m, "adc_clk_buf", "o", spi.clk)
    cipo = buffer(m, "adc_cipo_buf", "i", spi.cipo)
    m.d.comb += [cs.o.eq(board.adc_cs), clk.o.eq(board.adc_sclk), board.adc_cipo.eq(cipo.i)]


class De0NanoTop(wiring.Component):
    """:class:`BoardTop` on the DE0-Nano's resources (``boards.de0_nano.DE0NanoPlatform``).

    Takes the same arguments as :class:`BoardTop`; ``board.sensor`` selects ``ext_adc 0`` or
    ``spi_adc 0``; channel ``i`` drives ``hbridge i``; LEDs 0-7 show :data:`LED_BITS`.
    """

    def __init__(self, cfg, board=None, core=None):
        self.board = BoardTop(cfg, board, core)
        super().__init__({})

    def elaborate(self, platform):
        m = Module()
        b = self.board
        m.submodules.board = b

        def buf(name, direction, port):
            return buffer(m, name, direction, port)

        wire_uart(m, platform, b)
        if b.sensor == "ext_adc":
            spi = platform.request("ext_adc", 0, dir="-")
        else:
            spi = platform.request("spi_adc", 0, dir="-")
            copi = buf("adc_copi_buf", "o", spi.copi)
            m.d.comb += copi.o.eq(b.adc_copi)
        wire_adc(m, b, spi)
        for i in range(b.cfg.channels):
            bridge = platform.request("hbridge", i, dir="-")
            for pin, sig in (("a", b.pwm_a), ("b", b.pwm_b), ("en", b.pwm_en)):
                o = buf(f"hbridge_{i}_{pin}_buf", "o", getattr(bridge, pin))
                m.d.comb += o.o.eq(sig[i])
        for k in range(8):
            led = buf(f"led_{k}_buf", "o", platform.request("led", k, dir="-"))
            m.d.comb += led.o.eq(b.leds[k])
        return m
