"""N-channel H-bridge PWM with complementary (locked-antiphase) outputs and dead band.

Drive scheme
------------
Each channel drives one full H-bridge with two gate signals, ``a`` and ``b``:

* ``a`` turns on the diagonal that puts ``+V_supply`` across the coil (leg 1 high side, leg 2
  low side), ``b`` the other diagonal (``-V_supply``);
* ``a`` and ``b`` are complementary (locked antiphase, bipolar PWM) with a dead band of
  ``dead_cycles`` clock cycles in which both are off, after every edge.

Locked antiphase was chosen over sign-magnitude because the mean coil voltage is linear in the
duty cycle whatever the current does (no dependence on freewheeling paths), which is what the
ADRC's input gain ``b`` assumes: ``V_mean = V_supply * (t_a - t_b) / T_pwm``.

Voltage code
------------
The input of a channel is a signed ``code_width``-bit integer whose full scale
``FS = 2**(code_width - 1) - 1`` equals the supply voltage; ``-2**(code_width - 1)`` saturates to
``-FS``. The raw on-time of ``a`` (before the dead band) is

    on_a = round(P * (FS + code) / (2 * FS))      P = pwm period in clock cycles

so ``on_a - (P - on_a) = P * code / FS`` within one count. The dead band is cut from the start of
each pulse (rising edges are delayed by ``dead_cycles``; falling edges are immediate), so it takes
the same time from both diagonals and cancels in ``t_a - t_b`` as long as both raw pulses are
longer than the dead band; nearer full scale than that the short pulse vanishes (the usual
dead-time minimum-pulse effect). At full scale the active diagonal stays on for the whole period.

Codes are latched on ``strobe`` and take effect at the next period boundary, so a period is never
cut short by an update.
"""

from amaranth import Module, Mux, Signal, unsigned
from amaranth.hdl import signed
from amaranth.lib import data, wiring
from amaranth.lib.wiring import In, Out

from gen.checks import check_int, check_real
from hdl._validating import validating

__all__ = ["HBridgePwm"]


class HBridgePwm(wiring.Component):
    """N-channel locked-antiphase PWM with dead band for H-bridges.

    Parameters
    ----------
    channels : int
        Number of H-bridges, 1 to 8.
    code_width : int
        Width of the signed voltage code, 4 to 24 bits.
    clk_freq_hz : float
        Frequency of the ``sync`` domain.
    pwm_freq_hz : float
        PWM frequency, from 20 kHz (well above the coil's electrical corner of about 4.2 kHz and
        above hearing) to ``clk_freq_hz / 100`` (at least 100 counts of resolution). The period is
        ``round(clk_freq_hz / pwm_freq_hz)`` cycles; see :attr:`pwm_freq_hz`.
    dead_cycles : int
        Dead band in clock cycles, 0 to ``period // 8``.

    Members
    -------
    code : In(data.ArrayLayout(signed(code_width), channels))
        Voltage code per channel (full scale = supply voltage).
    strobe : In(1)
        Latch ``code``; applied at the next period boundary.
    enable : In(1)
        Bridge enable. While low all gates are off and ``en`` is low.
    a, b : Out(channels)
        Gate signals of the positive and the negative diagonal, registered.
    en : Out(channels)
        Bridge enable outputs.
    period_start : Out(1)
        One-cycle pulse on the first cycle of every PWM period.
    """

    def __init__(self, *, channels=3, code_width=16, clk_freq_hz=50e6, pwm_freq_hz=25e3,
                 dead_cycles=10):
        with validating(self):
            check_int("channels", channels, 1, 8)
            check_int("code_width", code_width, 4, 24)
            check_real("clk_freq_hz", clk_freq_hz, 1e3)
            check_real("pwm_freq_hz", pwm_freq_hz, 20e3, clk_freq_hz / 100,
                       note="20 kHz to clk_freq_hz / 100")
            period = round(clk_freq_hz / pwm_freq_hz)
            check_int("dead_cycles", dead_cycles, 0, period // 8)

        self._channels = channels
        self._code_width = code_width
        self._period = period
        self._clk_freq_hz = clk_freq_hz
        self._dead_cycles = dead_cycles
        self._full_scale = 2 ** (code_width - 1) - 1
        # on_a = ((FS + code) * K + 2**(S-1)) >> S approximates P*(FS+code)/(2FS); with
        # S = code_width + 4 the constant's rounding moves on_a by less than 1/32 count.
        self._shift = code_width + 4
        self._scale = round(period * 2 ** self._shift / (2 * self._full_scale))

        super().__init__({
            "code": In(data.ArrayLayout(signed(code_width), channels)),
            "strobe": In(1),
            "enable": In(1),
            "a": Out(channels),
            "b": Out(channels),
            "en": Out(channels),
            "period_start": Out(1),
        })

    @property
    def channels(self):
        return self._channels

    @property
    def code_width(self):
        return self._code_width

    @property
    def full_scale(self):
        """Code that corresponds to the full supply voltage."""
        return self._full_scale

    @property
    def period(self):
        """PWM period in clock cycles."""
        return self._period

    @property
    def pwm_freq_hz(self):
        """Actual PWM frequency."""
        return self._clk_freq_hz / self._period

    @property
    def dead_cycles(self):
        return self._dead_cycles

    def on_cycles(self, code):
        """Raw on-time of ``a`` (before the dead band) for ``code``, as the hardware computes it."""
        code = max(-self._full_scale, min(self._full_scale, code))
        return ((self._full_scale + code) * self._scale + (1 << (self._shift - 1))) >> self._shift

    def elaborate(self, platform):
        m = Module()
        P, dead, FS = self._period, self._dead_cycles, self._full_scale

        counter = Signal(range(P))
        last = counter == P - 1
        m.d.sync += counter.eq(Mux(last, 0, counter + 1))
        m.d.comb += self.period_start.eq(counter == 0)

        for i in range(self._channels):
            code = self.code[i]
            # FS + code + 1 (code saturated at -FS): the code with its sign bit flipped (offset
            # binary, code + 2**(w - 1)) needs no adder; the + 1 moves into the constant of the
            # product, (FS + code) * K + 2**(S-1) == latched * K + (2**(S-1) - K), so on_a is
            # exactly :meth:`on_cycles`.
            latched = Signal(unsigned(self._code_width), name=f"offset_{i}", init=1)
            pending = Signal(range(P + 1), name=f"pending_on_{i}")
            on = Signal(range(P + 1), name=f"on_{i}", init=P // 2)
            with m.If(self.strobe):
                m.d.sync += latched.eq(Mux(code < -FS, 1, code.as_unsigned()
                                           ^ (1 << (self._code_width - 1))))
            product = latched * self._scale + ((1 << (self._shift - 1)) - self._scale)
            m.d.sync += pending.eq(product >> self._shift)
            with m.If(last):
                m.d.sync += on.eq(pending)

            # Raw diagonal commands for the next cycle, from the next counter value, so that the
            # registered outputs line up with ``counter``.
            next_count = Mux(last, 0, counter + 1)
            next_on = Mux(last, pending, on)
            raw_a = next_count < next_on
            raw_b = ~raw_a

            # Rising edges delayed by ``dead`` cycles: a gate turns on only after its raw command
            # has been on for ``dead`` cycles; it turns off at once. raw_a and raw_b are
            # complementary, so one counter serves both: the cycles since raw_a last changed
            # (saturating at ``dead``), which is the on-time so far of whichever of the two
            # was on in the previous cycle (``prev_a`` tells which).
            if dead:
                prev_a = Signal(name=f"prev_a_{i}")
                run = Signal(range(dead + 1), name=f"run_{i}")
                m.d.sync += [prev_a.eq(raw_a),
                             run.eq(Mux(raw_a != prev_a, 1, Mux(run == dead, dead, run + 1)))]
                gate_a = raw_a & prev_a & (run == dead)
                gate_b = raw_b & ~prev_a & (run == dead)
            else:
                gate_a, gate_b = raw_a, raw_b
            m.d.sync += [
                self.a[i].eq(gate_a & self.enable),
                self.b[i].eq(gate_b & self.enable),
                self.en[i].eq(self.enable),
            ]
        return m
