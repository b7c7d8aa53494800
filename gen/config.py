"""The one configuration object that drives tables, models, RTL, reports and tests.

Everything a user tunes lives in :class:`AdrcConfig`. It is validated on construction: a bad value
raises ``ValueError`` (or ``TypeError``) naming the parameter, its value and the allowed range.
Checks that need derived quantities (observer stability, fixed-point ranges, the tf table) are
done by :func:`gen.design.derive`, which every consumer calls, so an invalid configuration cannot
reach the generator.

Units: time in seconds (``_s``), frequency in hertz (``_hz``), bandwidths in rad/s, positions in
ADC counts, velocities in counts per control tick, voltages in volts.
"""

import functools
from dataclasses import asdict, dataclass, field, replace

from gen import checks

__all__ = ["AdrcConfig", "PRESETS", "preset", "swept_configs", "ConfigError"]


class ConfigError(ValueError):
    """A configuration value outside its allowed range (a ``ValueError``)."""


OBSERVER_FORMS = ("current", "printed")


# The one validator (gen.checks), raising ConfigError for a value out of its range.
_check_int = functools.partial(checks.check_int, error=ConfigError)
_check_real = functools.partial(checks.check_real, error=ConfigError)
_check_pow2 = functools.partial(checks.check_pow2, error=ConfigError)


@dataclass(frozen=True)
class AdrcConfig:
    """Parameters of the three-channel ADRC core.

    Members
    -------
    channels : int
        Number of synchronous actuator channels (1..8; the manipulator has 3).
    clock_hz : float
        System clock (the DE0-Nano's 50 MHz oscillator).
    period_s : float
        Control period T; must be a whole number of clock cycles.
    sensor_bits : int
        Width of the unsigned position samples (ADC counts); the stroke spans the full range.
    wc, wo : float
        Controller and observer bandwidths (rad/s), paper eqs. (11)-(13).
    b : float
        Plant gain of eq. (2) in counts/s^2 per volt.
    alpha_p, delta_p : float
        fal() exponent and linear zone (counts) of the position error.
    alpha_v, delta_v : float
        fal() exponent and linear zone (counts per tick) of the velocity error.
    supply_volts : float
        Bridge supply: the control output saturates at +-supply_volts.
    observer_form : str
        ``"current"`` (predict with the zero-order-hold model, correct with the new sample; the
        eq. (13) gains put all poles at exp(-wo T)) or ``"printed"`` (eq. (10) as printed).
    feedforward : bool
        Add the profile's acceleration (difference of reference velocities) to u0. Off in the
        paper's presets.
    cycloid_lut_bits : int
        log2 of the cycloid LUT depth; the LUT covers t/tf in [0, 1/2] (symmetry gives the rest).
    gamma_frac_bits : int
        Fraction bits of gamma = 1 - cos(2 pi t/tf) in [0, 2].
    phase_frac_bits : int
        Fraction bits of the phase t/tf and of the stored 1/tf (per tick).
    tf_segments : int
        Number of equal stroke segments of the tf table (the paper uses 4); a power of two.
    tf_supply_fraction : float
        Fraction of the supply the feed-forward part of a maneuver may use when the tf table is
        derived (the rest is left to feedback and disturbance rejection).
    tf_min_s : float
        Shortest transient time allowed in the tf table.
    fal_addr_bits : int
        n: each fal() ROM holds 2**n slope/intercept pairs over [0, x_max].
    fal_p_xmax_counts, fal_v_xmax_counts_per_tick : int
        x_max of the position / velocity fal() (powers of two). Beyond x_max the fal() input is
        clamped, so the n-PD saturates there.
    state_frac_bits : int
        Fraction bits of the observer states, the reference and the intermediate sums.
    coef_bits : int
        Width of the unsigned coefficient port of the shared multiplier (gains, gamma, slopes,
        1/tf). 18 matches the Cyclone IV 18x18 multiplier.
    data_bits : int
        Width of the signed data port of the shared multiplier; data operands are rounded to it.
    u_frac_bits : int
        Fraction bits of the control output in volts.
    motor_constant_n_per_a, coil_resistance_ohm, coulomb_n, viscous_n_s_per_m : float
        Actuator parameters (Table I), used only to derive the tf table.
    sensor_gain_counts_per_um : float
        Sensor gain (Table I, simulation), used only to derive the tf table.
    """

    channels: int = 3
    clock_hz: float = 50e6
    period_s: float = 48e-6
    sensor_bits: int = 16
    wc: float = 450.0
    wo: float = 6500.0
    b: float = 0.75e8
    alpha_p: float = 0.50
    delta_p: float = 50.0
    alpha_v: float = 2.00
    delta_v: float = 5.0
    supply_volts: float = 24.0
    observer_form: str = "current"
    feedforward: bool = False
    cycloid_lut_bits: int = 10
    gamma_frac_bits: int = 16
    phase_frac_bits: int = 24
    tf_segments: int = 4
    tf_supply_fraction: float = 0.5
    tf_min_s: float = 5e-3
    fal_addr_bits: int = 8
    fal_p_xmax_counts: int = 2048
    fal_v_xmax_counts_per_tick: int = 256
    state_frac_bits: int = 20
    coef_bits: int = 18
    data_bits: int = 28
    u_frac_bits: int = 12
    motor_constant_n_per_a: float = 3.31
    coil_resistance_ohm: float = 8.7
    coulomb_n: float = 0.5
    viscous_n_s_per_m: float = 0.16
    sensor_gain_counts_per_um: float = 5.46
    name: str = field(default="custom", compare=False)

    def __post_init__(self):
        _check_int("channels", self.channels, 1, 8)
        _check_real("clock_hz", self.clock_hz, 1e6, 500e6)
        _check_real("period_s", self.period_s, 1e-6, 1e-2)
        cycles = self.clock_hz * self.period_s
        if abs(cycles - round(cycles)) > 1e-6 * max(1.0, cycles):
            raise ConfigError(
                f"period_s = {self.period_s} is {cycles:.6f} clock cycles at clock_hz = "
                f"{self.clock_hz}: it must be a whole number of cycles")
        _check_int("sensor_bits", self.sensor_bits, 8, 24)
        _check_real("wc", self.wc, 0.0, 1e5, low_open=True)
        _check_real("wo", self.wo, 0.0, 1e6, low_open=True)
        _check_real("b", self.b, 0.0, 1e15, low_open=True)
        _check_real("alpha_p", self.alpha_p, 0.0, 4.0, low_open=True)
        _check_real("alpha_v", self.alpha_v, 0.0, 4.0, low_open=True)
        _check_pow2("fal_p_xmax_counts", self.fal_p_xmax_counts, 1, 2**20)
        _check_pow2("fal_v_xmax_counts_per_tick", self.fal_v_xmax_counts_per_tick, 1, 2**20)
        _check_real("delta_p", self.delta_p, 0.0, float(self.fal_p_xmax_counts), low_open=True)
        _check_real("delta_v", self.delta_v, 0.0, float(self.fal_v_xmax_counts_per_tick),
                    low_open=True)
        _check_real("supply_volts", self.supply_volts, 0.0, 1000.0, low_open=True)
        checks.check_one_of("observer_form", self.observer_form, OBSERVER_FORMS,
                            error=ConfigError)
        checks.check_bool("feedforward", self.feedforward)
        _check_int("cycloid_lut_bits", self.cycloid_lut_bits, 4, 14)
        _check_int("gamma_frac_bits", self.gamma_frac_bits, 8, 24)
        _check_int("phase_frac_bits", self.phase_frac_bits, 12, 32)
        _check_pow2("tf_segments", self.tf_segments, 1, 64)
        _check_real("tf_supply_fraction", self.tf_supply_fraction, 0.0, 1.0, low_open=True)
        _check_real("tf_min_s", self.tf_min_s, 0.0, 10.0, low_open=True)
        _check_int("fal_addr_bits", self.fal_addr_bits, 2, 12)
        _check_int("state_frac_bits", self.state_frac_bits, 8, 32)
        _check_int("coef_bits", self.coef_bits, 12, 36)
        _check_int("data_bits", self.data_bits, 18, 48)
        _check_int("u_frac_bits", self.u_frac_bits, 4, 24)
        for name in ("motor_constant_n_per_a", "coil_resistance_ohm",
                     "sensor_gain_counts_per_um"):
            _check_real(name, getattr(self, name), 0.0, 1e6, low_open=True)
        for name in ("coulomb_n", "viscous_n_s_per_m"):
            _check_real(name, getattr(self, name), 0.0, 1e6)

    # Derived quantities that need nothing but the fields.
    @property
    def tick_cycles(self):
        """Clock cycles per control period (2,400 at 50 MHz and 48 us)."""
        return round(self.clock_hz * self.period_s)

    @property
    def sensor_max_counts(self):
        return (1 << self.sensor_bits) - 1

    def replace(self, **changes):
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)

    def to_dict(self):
        return asdict(self)


#: The paper's Table III, "simulation" and "experiment" columns.
PRESETS = {
    "simulation": AdrcConfig(name="simulation", wc=450.0, wo=6500.0, b=0.75e8, period_s=48e-6,
                             alpha_p=0.50, delta_p=50.0, alpha_v=2.00, delta_v=5.0,
                             # 17: the widest register-file slot (p - z1, z1 + z2) is then 36
                             # bits, one block RAM word (M9K 256 x 36) instead of two
                             state_frac_bits=17),
    "experiment": AdrcConfig(name="experiment", wc=525.0, wo=1700.0, b=0.75e8, period_s=48e-6,
                             alpha_p=0.75, delta_p=30.0, alpha_v=1.25, delta_v=5.0,
                             # 17 as in the simulation preset: 36-bit register-file words
                             # (fewer M9K and LEs on the board's core: docs/measurements.md)
                             state_frac_bits=17),
}


def preset(preset_name, **changes):
    """A Table III preset, optionally with some fields changed."""
    base = PRESETS[checks.check_one_of("preset", preset_name, PRESETS, error=ConfigError)]
    return base.replace(**changes) if changes else base


def swept_configs():
    """The configurations the equality runs and the digest fixture sweep beside the
    simulation preset, by name: each exercises a different part of the generator (observer
    form, channel count, table sizes, widths, feed-forward)."""
    return {
        "experiment": preset("experiment"),
        "printed": preset("simulation", observer_form="printed", name="printed"),
        "one_channel": preset("experiment", channels=1, name="one_channel"),
        "five_channels": preset("simulation", channels=5, name="five_channels"),
        "small_tables": preset("simulation", cycloid_lut_bits=7, fal_addr_bits=5, tf_segments=8,
                               name="small_tables"),
        "narrow": preset("simulation", state_frac_bits=14, data_bits=22, coef_bits=14,
                         u_frac_bits=8, gamma_frac_bits=12, phase_frac_bits=20, name="narrow"),
        "wide_feedforward": preset("simulation", state_frac_bits=26, data_bits=34,
                                   coef_bits=25, feedforward=True, fal_p_xmax_counts=4096,
                                   name="wide_ff"),
    }
