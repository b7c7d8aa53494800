"""SPI masters for the sensors: the DE0-Nano's on-board ADC128S022 and an external 16-bit ADC.

Both use one 16-bit frame engine (:class:`SpiFrame`): CS asserted, 16 SCLK periods of
``2 * sclk_div`` clock cycles, data out (COPI) changed on SCLK falling edges, data in (CIPO)
sampled on SCLK rising edges, MSB first. With SCLK idle high this is SPI mode 3 (what the
ADC128S022 is specified for); with idle low it is mode 0; the sampling edge is the same.

ADC128S022 (TI/National, 12 bit, 8 channels, 0.8-3.2 MHz SCLK): DIN bits 13..11 of a frame
(latched on rising edges 3-5) select the channel converted in the *next* frame; DOUT carries
4 leading zeros and the 12-bit result MSB first. A scan of ``n`` channels therefore takes ``n + 1``
frames; the first result of a scan (the previous address) is discarded. At 50 MHz,
``sclk_div = 8`` gives 3.125 MHz and a 3-channel scan of about 22 us, inside one 48 us tick.

Scaling to 16-bit counts: ``counts = x << 4 | x >> 8`` maps 0..4095 onto 0..65535 exactly
(0 -> 0, 4095 -> 65535), is monotonic, and differs from the ideal ``x * 65535 / 4095`` by less
than one count, so the controller sees full-scale 16-bit counts whatever the sensor's ADC.
"""

from amaranth import Cat, Module, Signal
from amaranth.lib import data, stream, wiring
from amaranth.lib.wiring import In, Out

from gen.checks import check_int
from hdl._validating import validating

__all__ = ["SpiFrame", "Adc128s022", "SpiAdc16Reader", "scale_12_to_16", "SampleLayout"]

FRAME_BITS = 16


def scale_12_to_16(x):
    """Software model of the 12- to 16-bit scaling (bit replication)."""
    return (x << 4) | (x >> 8)


#: A sample of the ADC128S022: channel number and scaled counts.
SampleLayout = data.StructLayout({"channel": 3, "counts": 16})


def _pins(sclk_idle):
    return {
        "sclk": Out(1, init=sclk_idle),
        "cs": Out(1),     # active high; the platform's ``cs`` subsignal is PinsN (CS_N on the pin)
        "copi": Out(1),
        "cipo": In(1),
    }


class SpiFrame(wiring.Component):
    """One 16-bit full-duplex SPI frame on ``start``.

    Parameters
    ----------
    sclk_div : int
        SCLK half period in clock cycles, 1 to 255 (SCLK = clk / (2 * sclk_div)).
    sclk_idle : int
        SCLK level between frames: 1 (mode 3) or 0 (mode 0).

    Members
    -------
    start : In(1)
        Start a frame with ``tx_word``; ignored while ``busy``.
    tx_word : In(16)
        Word shifted out on COPI, MSB first.
    rx_word : Out(16)
        Word shifted in from CIPO; valid from ``done`` until the next frame's first rising edge.
    busy : Out(1)
    done : Out(1)
        One-cycle pulse at the end of a frame (after the CS high time).
    sclk, cs, copi : Out(1); cipo : In(1)
        The SPI pins; ``cs`` is active high.
    """

    def __init__(self, *, sclk_div=8, sclk_idle=1):
        with validating(self):
            check_int("sclk_div", sclk_div, 1, 255)
            check_int("sclk_idle", sclk_idle, 0, 1)
        self._sclk_div = sclk_div
        self._sclk_idle = sclk_idle
        super().__init__({
            "start": In(1), "tx_word": In(FRAME_BITS), "rx_word": Out(FRAME_BITS),
            "busy": Out(1), "done": Out(1), **_pins(sclk_idle),
        })

    def elaborate(self, platform):
        m = Module()
        div = self._sclk_div
        timer = Signal(range(div))
        bit = Signal(range(FRAME_BITS))
        tx = Signal(FRAME_BITS)
        rx = Signal(FRAME_BITS)
        expired = timer == 0
        with m.If(~expired):
            m.d.sync += timer.eq(timer - 1)

        with m.FSM() as fsm:
            with m.State("IDLE"):
                with m.If(self.start):
                    # CS setup time of one half period before the first edge.
                    m.d.sync += [self.cs.eq(1), tx.eq(self.tx_word), bit.eq(0),
                                 timer.eq(div - 1)]
                    m.next = "SETUP"
            with m.State("SETUP"):
                with m.If(expired):
                    m.d.sync += [self.sclk.eq(0), self.copi.eq(tx[-1]), tx.eq(tx << 1),
                                 timer.eq(div - 1)]
                    m.next = "LOW"
            with m.State("LOW"):
                with m.If(expired):
                    # Sample at the rising edge: CIPO has been stable since the falling edge.
                    m.d.sync += [self.sclk.eq(1), rx.eq(Cat(self.cipo, rx[:-1])),
                                 timer.eq(div - 1)]
                    m.next = "HIGH"
            with m.State("HIGH"):
                with m.If(expired):
                    m.d.sync += timer.eq(div - 1)
                    with m.If(bit == FRAME_BITS - 1):
                        m.d.sync += [self.sclk.eq(self._sclk_idle), self.cs.eq(0)]
                        m.next = "HOLD"
                    with m.Else():
                        # COPI changes on the falling edge, half a period before the ADC latches.
                        m.d.sync += [self.sclk.eq(0), self.copi.eq(tx[-1]), tx.eq(tx << 1),
                                     bit.eq(bit + 1)]
                        m.next = "LOW"
            with m.State("HOLD"):
                # CS high time of one half period between frames.
                with m.If(expired):
                    m.d.comb += self.done.eq(1)
                    m.next = "IDLE"
        m.d.comb += [self.busy.eq(~fsm.ongoing("IDLE")), self.rx_word.eq(rx)]
        return m


class Adc128s022(wiring.Component):
    """Scan a list of ADC128S022 channels on ``start`` and stream out 16-bit scaled samples.

    Parameters
    ----------
    channels : sequence of int
        Channels to convert, in order, 1 to 8 distinct values in 0..7.
    sclk_div : int
        SCLK half period in clock cycles, 1 to 255; 8 at 50 MHz (3.125 MHz) respects the
        ADC's 3.2 MHz maximum.

    Members
    -------
    start : In(1)
        Start a scan; ignored while ``busy``.
    samples : Out(stream.Signature(SampleLayout))
        One sample per scanned channel, in ``channels`` order. A sample is held for one cycle
        only (the scan does not stall), so ``ready`` is not used.
    busy : Out(1)
    sclk, cs, copi : Out(1); cipo : In(1)
        Pins of the platform's ``spi_adc`` resource.
    """

    def __init__(self, *, channels=(0, 1, 2), sclk_div=8):
        with validating(self):
            channels = tuple(channels)
            if not 1 <= len(channels) <= 8:
                raise ValueError(f"channels must have 1 to 8 entries, not {len(channels)}")
            for ch in channels:
                check_int("channel", ch, 0, 7)
            if len(set(channels)) != len(channels):
                raise ValueError(f"channels must be distinct, not {channels!r}")
            check_int("sclk_div", sclk_div, 1, 255)
        self._channels = channels
        self._sclk_div = sclk_div
        super().__init__({
            "start": In(1), "samples": Out(stream.Signature(SampleLayout)), "busy": Out(1),
            **_pins(1),
        })

    @property
    def channels(self):
        return self._channels

    def elaborate(self, platform):
        m = Module()
        m.submodules.frame = frame = SpiFrame(sclk_div=self._sclk_div, sclk_idle=1)
        m.d.comb += [self.sclk.eq(frame.sclk), self.cs.eq(frame.cs), self.copi.eq(frame.copi),
                     frame.cipo.eq(self.cipo)]

        n = len(self._channels)
        index = Signal(range(n + 1))   # frame number within the scan
        running = Signal()
        # Address sent in frame k: channel k (the last frame repeats the first; its result is
        # never used).
        address = Signal(3)
        with m.Switch(index):
            for k in range(n + 1):
                with m.Case(k):
                    m.d.comb += address.eq(self._channels[k % n])
        m.d.comb += frame.tx_word.eq(address << 11)
        # Frame k carries the conversion addressed in frame k - 1.
        result_channel = Signal(3)
        with m.Switch(index):
            for k in range(1, n + 1):
                with m.Case(k):
                    m.d.comb += result_channel.eq(self._channels[k - 1])

        with m.If(~running & self.start):
            m.d.sync += [running.eq(1), index.eq(0)]
        m.d.comb += frame.start.eq(running & ~frame.busy)
        with m.If(frame.done):
            m.d.sync += index.eq(index + 1)
            with m.If(index == n):
                m.d.sync += running.eq(0)
        raw = frame.rx_word[:12]
        m.d.comb += [
            self.samples.valid.eq(frame.done & (index != 0)),
            self.samples.payload.channel.eq(result_channel),
            self.samples.payload.counts.eq(Cat(raw[8:12], raw)),  # x << 4 | x >> 8
            self.busy.eq(running),
        ]
        return m


class SpiAdc16Reader(wiring.Component):
    """Read a generic 16-bit SPI ADC: CS low, 16 clocks, 16 data bits MSB first.

    Parameters
    ----------
    sclk_div : int
        SCLK half period in clock cycles, 1 to 255.
    sclk_idle : int
        SCLK level between frames, 1 (mode 3, default) or 0 (mode 0); data is sampled on the
        rising edge in both.

    Members
    -------
    start : In(1)
        Start a conversion read; ignored while ``busy``.
    sample : Out(stream.Signature(16))
        The 16-bit word, one-cycle ``valid`` (``ready`` is not used).
    busy : Out(1)
    sclk, cs : Out(1); cipo : In(1)
        Pins of the platform's ``ext_adc`` resource (no COPI).
    """

    def __init__(self, *, sclk_div=8, sclk_idle=1):
        with validating(self):
            check_int("sclk_div", sclk_div, 1, 255)
            check_int("sclk_idle", sclk_idle, 0, 1)
        self._sclk_div = sclk_div
        self._sclk_idle = sclk_idle
        pins = _pins(sclk_idle)
        del pins["copi"]
        super().__init__({"start": In(1), "sample": Out(stream.Signature(16)), "busy": Out(1),
                          **pins})

    def elaborate(self, platform):
        m = Module()
        m.submodules.frame = frame = SpiFrame(sclk_div=self._sclk_div, sclk_idle=self._sclk_idle)
        m.d.comb += [
            self.sclk.eq(frame.sclk), self.cs.eq(frame.cs), frame.cipo.eq(self.cipo),
            frame.tx_word.eq(0), frame.start.eq(self.start),
            self.sample.valid.eq(frame.done), self.sample.payload.eq(frame.rx_word),
            self.busy.eq(frame.busy),
        ]
        return m
