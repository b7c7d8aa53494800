"""Plant parameters on a command line (``make cosim``, ``python -m sim.experiments``).

:func:`add_plant_arguments` adds one option per :class:`~sim.plant.PlantConfig` parameter a
user varies (masses in grams, friction, noise, gravity); :func:`apply_plant_options` puts the
given ones into a configuration, whose own validation then rejects a bad value with its usual
message (parameter, value, allowed range), prefixed by the option that carried it. Each option
also declares its range in its own unit (:mod:`gen.cli`), the configuration's bound converted,
so that a value out of it is refused while parsing.
"""

from __future__ import annotations

import argparse
import dataclasses

from gen import cli
from sim.plant.plant import CENTRE_COUNTS, PlantConfig

__all__ = ["PLANT_OPTIONS", "add_plant_arguments", "plant_options", "apply_plant_options",
           "options_tag", "grams_to_kg"]


def grams_to_kg(grams: float) -> float:
    """Grams to kg through the decimal digits, so that 52.45 g is exactly ``52.45e-3``."""
    return float(f"{float(grams)!r}e-3")


#: option -> (PlantConfig field, conversion of the option's value, help, the option's range
#: in its unit: PlantConfig's bounds converted; the configuration checks the value again).
PLANT_OPTIONS = {
    "--moving-mass-g": ("moving_mass_kg", grams_to_kg,
                        "slider (moving) mass of every actuator, g",
                        cli.real_range(0.0, 10e3, low_open=True)),
    "--payload-g": ("payload_mass_kg", grams_to_kg,
                    "manipulator payload, g (Table II: 50; mass and inertia scale together)",
                    cli.real_range(0.0, 10e3)),
    "--coulomb-n": ("coulomb_n", float, "Coulomb friction of every slider, N",
                    cli.real_range(0.0, 100.0)),
    "--viscous-n-s-per-m": ("viscous_n_s_per_m", float,
                            "viscous friction of every slider, N s/m",
                            cli.real_range(0.0, 1000.0)),
    "--noise-counts": ("noise_counts", float, "half-width of the uniform sensor noise, counts",
                       cli.real_range(0.0, float(CENTRE_COUNTS))),
    "--gravity-m-s2": ("gravity_m_s2", float, "gravity along the actuator axes, m/s^2",
                       cli.real_range(0.0, 100.0)),
    "--input-delay-us": ("input_delay_s", lambda us: float(f"{float(us)!r}e-6"),
                         "time from each tick until its voltages reach the coils, us "
                         "(default: the core's latency from its schedule, as the manifest "
                         "gives it; 0: u(k) from the tick on, the loop before the latency "
                         "was modelled)",
                         cli.real_range(0.0, 10e3, high_open=True,
                                        note="and less than one tick, checked with the tick")),
}


def add_plant_arguments(parser: argparse.ArgumentParser, *, exclude=()) -> None:
    """Add the plant options (except those in ``exclude``) as a group of ``parser``.

    With a :class:`gen.cli.Parser` each option is refused out of its range while parsing;
    with a plain ``argparse`` parser the configuration's own checks refuse it
    (:func:`apply_plant_options`)."""
    group = parser.add_argument_group("plant parameters (default: the model's)")
    for flag, (_, _, text, allowed) in PLANT_OPTIONS.items():
        if flag not in exclude:
            kind = allowed if isinstance(parser, cli.Parser) else float
            group.add_argument(flag, type=kind, default=None, help=text)


def plant_options(args: argparse.Namespace) -> dict:
    """``{option: value}`` of the plant options given on the command line."""
    out = {}
    for flag in PLANT_OPTIONS:
        value = getattr(args, flag.lstrip("-").replace("-", "_"), None)
        if value is not None:
            out[flag] = value
    return out


def apply_plant_options(config: PlantConfig, options: dict) -> PlantConfig:
    """``config`` with the given plant options; ``ValueError`` naming the option, the
    parameter, its value and the allowed range if the configuration rejects one."""
    for flag, value in options.items():
        field, convert, _, _ = PLANT_OPTIONS[flag]
        try:
            config = dataclasses.replace(config, **{field: convert(value)})
        except (TypeError, ValueError) as exc:
            raise type(exc)(f"{flag} {value:g}: {exc}") from None
    return config


def options_tag(options: dict) -> str:
    """A file-name tag of the given options (``"_coulomb-n0.25_noise-counts4"``; ``""`` for
    none), so that runs with changed plants keep their results apart from the defaults'."""
    return "".join(f"_{flag.lstrip('-')}{value:g}" for flag, value in options.items())
