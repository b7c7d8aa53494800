"""Plant parameters on a command line (``make cosim``, ``python -m sim.experiments``).

:func:`add_plant_arguments` adds one option per :class:`~sim.plant.PlantConfig` parameter a
user varies (masses in grams, friction, noise, gravity); :func:`apply_plant_options` puts the
given ones into a configuration, whose own validation then rejects a bad value with its usual
message (parameter, value, allowed range), prefixed by the option that carried it.
"""

from __future__ import annotations

import argparse
import dataclasses

from sim.plant.plant import PlantConfig

__all__ = ["PLANT_OPTIONS", "add_plant_arguments", "plant_options", "apply_plant_options",
           "options_tag", "grams_to_kg"]


def grams_to_kg(grams: float) -> float:
    """Grams to kg through the decimal digits, so that 52.45 g is exactly ``52.45e-3``."""
    return float(f"{float(grams)!r}e-3")


#: option -> (PlantConfig field, conversion of the option's value, help).
PLANT_OPTIONS = {
    "--moving-mass-g": ("moving_mass_kg", grams_to_kg,
                        "slider (moving) mass of every actuator, g"),
    "--payload-g": ("payload_mass_kg", grams_to_kg,
                    "manipulator payload, g (Table II: 50; mass and inertia scale together)"),
    "--coulomb-n": ("coulomb_n", float, "Coulomb friction of every slider, N"),
    "--viscous-n-s-per-m": ("viscous_n_s_per_m", float,
                            "viscous friction of every slider, N s/m"),
    "--noise-counts": ("noise_counts", float, "half-width of the uniform sensor noise, counts"),
    "--gravity-m-s2": ("gravity_m_s2", float, "gravity along the actuator axes, m/s^2"),
    "--input-delay-us": ("input_delay_s", lambda us: float(f"{float(us)!r}e-6"),
                         "time from each tick until its voltages reach the coils, us "
                         "(default: the core's latency from its schedule, as the manifest "
                         "gives it; 0: u(k) from the tick on, the loop before the latency "
                         "was modelled)"),
}


def add_plant_arguments(parser: argparse.ArgumentParser, *, exclude=()) -> None:
    """Add the plant options (except those in ``exclude``) as a group of ``parser``."""
    group = parser.add_argument_group("plant parameters (default: the model's)")
    for flag, (_, _, text) in PLANT_OPTIONS.items():
        if flag not in exclude:
            group.add_argument(flag, type=float, default=None, help=text)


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
        field, convert, _ = PLANT_OPTIONS[flag]
        try:
            config = dataclasses.replace(config, **{field: convert(value)})
        except (TypeError, ValueError) as exc:
            raise type(exc)(f"{flag} {value:g}: {exc}") from None
    return config


def options_tag(options: dict) -> str:
    """A file-name tag of the given options (``"_coulomb-n0.25_noise-counts4"``; ``""`` for
    none), so that runs with changed plants keep their results apart from the defaults'."""
    return "".join(f"_{flag.lstrip('-')}{value:g}" for flag, value in options.items())
