"""Numbers of the board design that the gateware and the software both use: the u -> PWM code
scaling of :class:`hdl.board.BoardTop` (``pwm_code`` is its software model), and the board's
configuration :class:`BoardConfig` (the ``[board]`` section of a design file)."""

import dataclasses

from gen import checks
from gen.fixed import Q

__all__ = ["PWM_CODE_WIDTH", "SCALE_SHIFT", "pwm_scale", "pwm_code", "SENSORS", "LOG_VARIABLES",
           "BoardConfig", "log_formats"]

PWM_CODE_WIDTH = 16
# Scale constant precision of the u -> PWM code multiply: the rounding of the constant moves a
# code by < 2**-(SCALE_SHIFT - 17) counts at full scale.
SCALE_SHIFT = 24


def pwm_scale(u_limit_raw, code_width=PWM_CODE_WIDTH):
    full_scale = 2 ** (code_width - 1) - 1
    return round(full_scale * 2 ** SCALE_SHIFT / u_limit_raw)


def pwm_code(u_raw, u_limit_raw, code_width=PWM_CODE_WIDTH):
    """Software model of the u -> PWM code scaling (what the gateware computes)."""
    x = u_raw * pwm_scale(u_limit_raw, code_width)
    return (x + (1 << (SCALE_SHIFT - 1))) >> SCALE_SHIFT




def log_formats(design, variables, bits):
    """``[(name, source, stored)]``: the core's format of each logged variable and the
    ``bits``-wide signed format the logger stores it in (its integer bits, so it never
    saturates within the core's range, and as many of its fraction bits as fit)."""
    out = []
    for v in variables:
        src = getattr(design.fmt, v)
        int_bits = src.int_bits if src.signed else src.int_bits + 1
        if int_bits > bits:
            raise ValueError(f"bits = {bits} cannot hold {v} ({src}: {int_bits} integer bits "
                             f"with sign); allowed bits >= {int_bits}")
        frac = min(src.frac_bits, bits - int_bits)
        out.append((v, src, Q(True, bits - frac, frac)))
    return out


#: The board's sensor interfaces: a 16-bit SPI ADC on the GPIO header (one channel) or the
#: DE0-Nano's ADC128S022 (8 inputs, 12 bit scaled to 16).
SENSORS = ("ext_adc", "onboard")
#: Variables the logger can record; ``y`` is the sensor sample the core latched on that tick,
#: the others are core outputs of the same name.
LOG_VARIABLES = ("y", "ref", "z1", "z2", "z3", "u")


@dataclasses.dataclass(frozen=True)
class BoardConfig:
    """The board around the core (:class:`hdl.board.BoardTop`): the one home of its facts.

    The host tool, the board simulation and the fault runs take it too, so a default (115,200
    baud, the y, z2, z3, u log of 18 bits and 2,047 entries) is written here only. Validated on
    construction with :mod:`gen.checks` (what needs the core's configuration or latency is
    checked by :meth:`check_controller` and by ``BoardTop``).

    Members
    -------
    sensor : str
        ``"ext_adc"`` (a 16-bit SPI ADC on the GPIO header; one channel only), ``"onboard"``
        (the DE0-Nano's ADC128S022, 12 bit scaled to 16) or ``"auto"`` (``ext_adc`` for one
        channel, ``onboard`` for more: :meth:`resolved`).
    adc_channels : tuple of int or None
        ADC128S022 inputs of the core channels; ``None``: ``0 .. channels - 1``.
    sclk_div : int
        SPI SCLK half period in cycles (8: 3.125 MHz at 50 MHz, inside the ADC128S022's 3.2 MHz).
    baud : float
        UART bit rate.
    pwm_freq_hz : float or None
        PWM frequency; ``None``: one PWM period per control tick (20.83 kHz at 48 us), which
        keeps the PWM aligned with the core's updates. At least 20 kHz.
    dead_cycles : int
        Bridge dead band in clock cycles (10 = 200 ns at 50 MHz).
    tick_divider : int or None
        Clock cycles per control tick; ``None``: the controller's ``tick_cycles``. Only
        simulations shorten it (the per-tick arithmetic does not depend on it).
    log_variables, log_bits, log_channel, log_depth
        The logger's layout (:func:`hdl.io.logger.log_layout`): the paper's y, z2, z3, u of
        channel 0, 18-bit fields, 2,047 entries (98.26 ms at 48 us).
    valid_min_counts, valid_max_counts, max_missed_ticks
        The watchdog's limits (:class:`hdl.io.watchdog.Watchdog`).
    link_timeout_bits : int
        Inter-byte timeout of the frame parser in bit times (16 to 1000; 30 = 3 bytes).
    disturbance_limit_volts : float or None
        The watchdog's limit on the observer's disturbance estimate as the voltage that would
        cancel it; ``None``: :func:`hdl.board.default_disturbance_limit_volts`; 0: off.
    """

    sensor: str = "auto"
    adc_channels: tuple | None = None
    sclk_div: int = 8
    baud: float = 115200.0
    pwm_freq_hz: float | None = None
    dead_cycles: int = 10
    tick_divider: int | None = None
    log_variables: tuple = ("y", "z2", "z3", "u")
    log_bits: int = 18
    log_channel: int = 0
    log_depth: int = 2047
    valid_min_counts: int = 1
    valid_max_counts: int = 65534
    max_missed_ticks: int = 2
    link_timeout_bits: int = 30
    disturbance_limit_volts: float | None = None

    def __post_init__(self):
        checks.check_one_of("sensor", self.sensor, SENSORS + ("auto",))
        if self.adc_channels is not None:
            if not isinstance(self.adc_channels, (tuple, list)):
                raise TypeError(f"adc_channels must be a sequence of integers, not "
                                f"{self.adc_channels!r}")
            for ch in self.adc_channels:
                checks.check_int("adc_channels entry", ch, 0, 7)
            if len(set(self.adc_channels)) != len(self.adc_channels):
                raise ValueError(f"adc_channels = {list(self.adc_channels)} must be distinct")
            object.__setattr__(self, "adc_channels", tuple(self.adc_channels))
        checks.check_int("sclk_div", self.sclk_div, 1, 255)
        checks.check_real("baud", self.baud, 0.0, 1e8, low_open=True)
        if self.pwm_freq_hz is not None:
            checks.check_real("pwm_freq_hz", self.pwm_freq_hz, 20e3, 1e8)
        checks.check_int("dead_cycles", self.dead_cycles, 0, 10_000)
        if self.tick_divider is not None:
            checks.check_int("tick_divider", self.tick_divider, 1, 1 << 24)
        variables = self.log_variables
        if isinstance(variables, str) or not isinstance(variables, (tuple, list)):
            raise TypeError(f"log_variables must be a sequence of names, not {variables!r}")
        if not variables:
            raise ValueError("log_variables must name at least one of "
                             + ", ".join(LOG_VARIABLES))
        for v in variables:
            checks.check_one_of("log_variables entry", v, LOG_VARIABLES)
        if len(set(variables)) != len(variables):
            raise ValueError(f"log_variables must be distinct, not {list(variables)!r}")
        object.__setattr__(self, "log_variables", tuple(variables))
        checks.check_int("log_bits", self.log_bits, 8, 36)
        checks.check_int("log_channel", self.log_channel, 0, 7)
        checks.check_int("log_depth", self.log_depth, 1, 16384)
        checks.check_int("valid_min_counts", self.valid_min_counts, 0, 65535)
        checks.check_int("valid_max_counts", self.valid_max_counts, self.valid_min_counts,
                         65535)
        checks.check_int("max_missed_ticks", self.max_missed_ticks, 1, 255)
        checks.check_int("link_timeout_bits", self.link_timeout_bits, 16, 1000)
        if self.disturbance_limit_volts is not None:
            checks.check_real("disturbance_limit_volts", self.disturbance_limit_volts, 0.0,
                              1000.0)
        # 115200 and 115200.0 are one board (one design hash, one build)
        for name in ("baud", "pwm_freq_hz", "disturbance_limit_volts"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, float(value))

    def resolved(self, cfg):
        """A copy with ``sensor`` and ``adc_channels`` resolved for the controller ``cfg``,
        checked against it (:meth:`check_controller`)."""
        sensor = self.sensor
        if sensor == "auto":
            sensor = "ext_adc" if cfg.channels == 1 else "onboard"
        adc = self.adc_channels
        if sensor == "onboard" and adc is None:
            adc = tuple(range(cfg.channels))
        done = dataclasses.replace(self, sensor=sensor, adc_channels=adc)
        done.check_controller(cfg)
        return done

    def check_controller(self, cfg):
        """Raise ``ValueError`` if this board cannot carry the controller ``cfg``."""
        if self.sensor == "ext_adc" and cfg.channels != 1:
            raise ValueError(f"sensor 'ext_adc' reads one channel; channels is {cfg.channels} "
                             f"(use sensor = 'onboard')")
        if (self.sensor == "onboard" and self.adc_channels is not None
                and len(self.adc_channels) != cfg.channels):
            raise ValueError(f"adc_channels must have {cfg.channels} entries (one per "
                             f"channel), not {len(self.adc_channels)}")
        checks.check_int("log_channel", self.log_channel, 0, cfg.channels - 1)
        if self.disturbance_limit_volts is not None:
            checks.check_real("disturbance_limit_volts", self.disturbance_limit_volts, 0.0,
                              cfg.supply_volts)

    def tick_cycles(self, cfg):
        """Clock cycles per control tick on this board."""
        return cfg.tick_cycles if self.tick_divider is None else self.tick_divider

    def changes(self):
        """The fields that differ from the defaults (JSON-able): what keys a build cache."""
        default = BoardConfig()
        return {f.name: list(v) if isinstance(v, tuple) else v
                for f in dataclasses.fields(self)
                if (v := getattr(self, f.name)) != getattr(default, f.name)}

    def replace(self, **changes):
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)
