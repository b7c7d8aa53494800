"""The design file: one TOML file that says what every command builds and simulates.

A design file has four sections, each a typed, frozen dataclass validated with
:mod:`gen.checks`:

``[controller]``
    :class:`gen.config.AdrcConfig`: the controller's tuning and formats, and its assumptions
    about the plant (motor constant, coil resistance, friction, sensor gain), which set b and
    the tf table.
``[core]``
    :class:`CoreOptions`: how the core is built (pipeline by name, register-file read ports,
    where the microcode lives, run-time gains).
``[board]``
    :class:`gen.board.BoardConfig`: everything :class:`hdl.board.BoardTop` takes besides the
    controller and the core.
``[plant]``
    :class:`PlantSection`: the simulated plant's truth (a shipped model by name, or a user's
    MJCF with the names of its actuators and sensed joints), read by :mod:`sim.plant` only.

The presets stay in Python (:data:`gen.config.PRESETS` is what the paper's tables, the tests
and the digests are built from; a shipped TOML copy would be a second home to keep equal) and
:func:`dump` writes any design, a preset included, as a complete, commented file a user edits::

    python -m gen.design_file --preset experiment --dump my_rig.toml

Every section and key is optional: what a file leaves out keeps the preset's value
(``preset = "experiment"`` at the top level picks the preset the file starts from; default
``"experiment"``, the board's).

Errors (:class:`DesignFileError`, one line each, naming the file): an unknown section or key
names the closest known one; a bad value gives the :mod:`gen.checks` message prefixed by the
file, section and key. :func:`design_hash` is over a canonical form of ``[controller]``,
``[core]`` and ``[board]`` (the sections that shape the gateware): comments, key order, the
spelling of a number (``450`` or ``450.0``) and ``[plant]`` do not change it.
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import json
import math
import pathlib
import re
import sys
import textwrap
import tomllib
import types
import typing
from numbers import Integral

from gen import checks, cli, schedule
from gen.board import BoardConfig, log_formats
from gen.config import AdrcConfig
from gen.config import preset as controller_preset
from gen.design import derive
from gen.gains import tick_gains

__all__ = ["CoreOptions", "PlantSection", "DesignFile", "DesignFileError", "PIPELINE_NAMES",
           "SECTIONS", "DESIGN_PRESETS", "pipeline_named", "design_hash", "load", "loads",
           "preset", "dump", "dumps", "add_design_arguments", "resolve_design", "gain_words",
           "main"]

#: The pipelines a design names (``[core] pipeline``).
PIPELINE_NAMES = ("default", "slow_fabric")


def pipeline_named(name):
    """The :class:`gen.schedule.Pipeline` of ``[core] pipeline = name`` (looked up in
    :mod:`gen.schedule`, the pipelines' home)."""
    checks.check_one_of("pipeline", name, PIPELINE_NAMES)
    return {"default": schedule.DEFAULT_PIPELINE,
            "slow_fabric": schedule.SLOW_FABRIC_PIPELINE}[name]


class DesignFileError(ValueError):
    """A design file (or preset) that cannot be used: one line naming the file and the key."""


@dataclasses.dataclass(frozen=True)
class CoreOptions:
    """How the core is built (:class:`hdl.core.AdrcCore`'s options besides the controller).

    Members
    -------
    pipeline : str
        The datapath's pipeline by name: ``"default"`` or ``"slow_fabric"`` (more stages, more
        latency, for a slower fabric such as the iCE40 UP5K).
    read_ports : int
        Register-file read ports (1 or 2): two halve the latency, one saves a block RAM.
    ucode : str
        Where the microcode lives: ``"memory"`` (a ROM) or ``"logic"`` (a table in LUTs).
    lut_fold : bool
        Store half of the cycloid LUT and fold the rest when the table is symmetric.
    runtime_gains : bool
        Gain registers loadable at run time (the host's LOAD_GAINS); off: the gains are fixed.
    """

    pipeline: str = "default"
    read_ports: int = 2
    ucode: str = "memory"
    lut_fold: bool = True
    runtime_gains: bool = False

    def __post_init__(self):
        checks.check_one_of("pipeline", self.pipeline, PIPELINE_NAMES)
        checks.check_int("read_ports", self.read_ports, 1, 2)
        checks.check_one_of("ucode", self.ucode, ("memory", "logic"))
        checks.check_bool("lut_fold", self.lut_fold)
        checks.check_bool("runtime_gains", self.runtime_gains)

    def core_args(self):
        """Keyword arguments of :class:`hdl.core.AdrcCore` (and the emitters that build it)."""
        return {"runtime_gains": self.runtime_gains, "read_ports": self.read_ports,
                "ucode": self.ucode, "lut_fold": self.lut_fold,
                "pipeline": pipeline_named(self.pipeline)}

    def changes(self):
        """The fields that differ from the defaults (JSON-able): what keys a build cache."""
        default = CoreOptions()
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if getattr(self, f.name) != getattr(default, f.name)}


@dataclasses.dataclass(frozen=True)
class PlantSection:
    """The simulated plant's truth (``[plant]``); :mod:`sim.plant` builds it and checks a user's
    MJCF against it. A key left out (``None``) takes the controller's assumption where there
    is one (sensor gain, friction), else the plant model's own value.

    Members
    -------
    model : str
        A shipped model by name (``"single"``: the Table V voice coil; ``"manipulator"``: the
        three legs) or ``"auto"`` (``single`` for one channel, ``manipulator`` for three).
        Ignored when ``mjcf`` is given.
    mjcf : str
        A user's MJCF file (relative to the design file's folder); empty: the shipped model.
    actuators : tuple of str
        The MJCF's actuators (``dcmotor`` or ``motor``), one per controller channel.
    joints : tuple of str
        The sensed slide joints, one per channel, in channel order.
    sensor_gain_counts_per_um : float or None
        The sensor's true gain; default the controller's assumption.
    sensor_offset_counts : float or None
        The sensor's reading with the slider at the stroke centre; default the plant's 32768
        (mid-scale of the 16-bit word, which the experiments' targets assume: another offset
        is an error the controller does not know about).
    moving_mass_kg : float or None
        Mass of every sensed joint's body; default the model's.
    payload_mass_kg : float or None
        Manipulator only: the payload on the platform; default Table II's 50 g.
    perturbed_moving_mass_kg : float or None
        Table V's perturbed load (the moving mass of the perturbed rig); default the paper's
        52.45 g.
    coulomb_n, viscous_n_s_per_m : float or None
        Friction of every sensed joint; default the controller's assumption.
    noise_counts : float or None
        Half-width of the uniform sensor noise; default the plant's (the paper's 8 counts).
    sensor_lag_s : float or None
        Time constant of the sensor's lag; default the plant's (Table I: 300 us).
    gravity_m_s2 : float or None
        Gravity along the actuator axis; default the plant's 9.81.
    seed : int or None
        Sensor noise seed; default the plant's 0.
    """

    model: str = "auto"
    mjcf: str = ""
    actuators: tuple = ()
    joints: tuple = ()
    sensor_gain_counts_per_um: float | None = None
    sensor_offset_counts: float | None = None
    moving_mass_kg: float | None = None
    payload_mass_kg: float | None = None
    perturbed_moving_mass_kg: float | None = None
    coulomb_n: float | None = None
    viscous_n_s_per_m: float | None = None
    noise_counts: float | None = None
    sensor_lag_s: float | None = None
    gravity_m_s2: float | None = None
    seed: int | None = None

    def __post_init__(self):
        if not isinstance(self.model, str) or not self.model:
            raise TypeError(f"model must be a model name, not {self.model!r}")
        if not isinstance(self.mjcf, str):
            raise TypeError(f"mjcf must be a file name, not {self.mjcf!r}")
        for name in ("actuators", "joints"):
            value = getattr(self, name)
            if isinstance(value, str) or not all(isinstance(v, str) and v for v in value):
                raise TypeError(f"{name} must be a list of names, not {value!r}")
            object.__setattr__(self, name, tuple(value))
        if self.mjcf and not self.joints:
            raise ValueError("mjcf needs joints: the names of the sensed joints, one per "
                             "channel")
        if self.mjcf and not self.actuators:
            raise ValueError("mjcf needs actuators: the names of its actuators, one per "
                             "channel")
        if not self.mjcf and (self.actuators or self.joints):
            raise ValueError("actuators and joints name the parts of a user's mjcf: give "
                             "mjcf too (the shipped models know their own)")
        positive = ("sensor_gain_counts_per_um", "moving_mass_kg", "perturbed_moving_mass_kg")
        for name in positive:
            if getattr(self, name) is not None:
                checks.check_real(name, getattr(self, name), 0.0, 1e6, low_open=True)
        for name in ("payload_mass_kg", "coulomb_n", "viscous_n_s_per_m", "noise_counts",
                     "sensor_lag_s", "gravity_m_s2"):
            if getattr(self, name) is not None:
                checks.check_real(name, getattr(self, name), 0.0, 1e6)
        if self.sensor_offset_counts is not None:
            checks.check_real("sensor_offset_counts", self.sensor_offset_counts, 0.0, 65535.0)
        if self.seed is not None:
            checks.check_int("seed", self.seed, 0, 2**63 - 1)

    def model_for(self, channels):
        """The shipped model's name for ``channels`` (``"auto"`` resolved)."""
        if self.model != "auto":
            return self.model
        return "single" if channels == 1 else "manipulator"


#: Section name -> its dataclass.
SECTIONS = {"controller": AdrcConfig, "core": CoreOptions, "board": BoardConfig,
            "plant": PlantSection}


@dataclasses.dataclass(frozen=True)
class DesignFile:
    """A whole design: the typed sections of a design file (or of a preset).

    Members
    -------
    controller : AdrcConfig
    core : CoreOptions
    board : BoardConfig
        Resolved for the controller (``sensor`` and ``adc_channels`` filled in).
    plant : PlantSection
    source : str
        Where it came from: the file's path or ``"preset NAME"``.
    """

    controller: AdrcConfig
    core: CoreOptions = CoreOptions()
    board: BoardConfig = BoardConfig()
    plant: PlantSection = PlantSection()
    source: str = dataclasses.field(default="", compare=False)

    @property
    def hash(self):
        """:func:`design_hash` of the controller, core and board."""
        return design_hash(self.controller, self.core, self.board)

    def replace(self, **changes):
        return dataclasses.replace(self, **changes)

    def describe(self):
        """What an output records about its design (JSON-able)."""
        return {"source": self.source, "hash": self.hash,
                "controller": _canonical(self.controller), "core": _canonical(self.core),
                "board": _canonical(self.board), "plant": _canonical(self.plant)}


# --- canonical form and hash ------------------------------------------------------------------

def _float_field(tp):
    """Whether a field annotation is ``float`` or ``float | None``."""
    if tp is float:
        return True
    return isinstance(tp, types.UnionType) and float in typing.get_args(tp)


def _canonical(section):
    """``{field: value}`` of a section with one spelling per value: ints in float fields as
    floats, tuples as lists; ``AdrcConfig.name`` (a label, not a design) left out."""
    hints = typing.get_type_hints(type(section))
    out = {}
    for f in dataclasses.fields(section):
        if not f.compare:
            continue
        value = getattr(section, f.name)
        if (_float_field(hints[f.name]) and isinstance(value, Integral)
                and not isinstance(value, bool)):
            value = float(value)
        if isinstance(value, tuple):
            value = list(value)
        out[f.name] = value
    return out


def design_hash(controller, core, board):
    """The design's identity: 16 hex digits (64 bits) of SHA-256 over the canonical JSON of
    ``[controller]``, ``[core]`` and ``[board]`` (``board`` resolved for ``controller``)."""
    if board.sensor == "auto" or (board.sensor == "onboard" and board.adc_channels is None):
        board = board.resolved(controller)
    text = json.dumps({"controller": _canonical(controller), "core": _canonical(core),
                       "board": _canonical(board)}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


# --- presets ----------------------------------------------------------------------------------

#: Design presets: the controller preset and its channels. ``experiment`` is the board's
#: design (the Table V rig: one channel); ``simulation`` the manipulator's (three).
DESIGN_PRESETS = {"experiment": 1, "simulation": 3}


def preset(name, **controller_changes):
    """The design of a preset: :func:`gen.config.preset` with the preset's channels, default
    core, board and plant."""
    checks.check_one_of("preset", name, DESIGN_PRESETS, error=DesignFileError)
    changes = {"channels": DESIGN_PRESETS[name], **controller_changes}
    try:
        cfg = controller_preset(name, **changes)
        return DesignFile(cfg, CoreOptions(), BoardConfig().resolved(cfg), PlantSection(),
                          source=f"preset {name}")
    except (TypeError, ValueError) as exc:
        raise DesignFileError(f"preset {name}: {exc}") from None


# --- loading ----------------------------------------------------------------------------------

def _closest(name, known):
    hit = difflib.get_close_matches(name, list(known), n=1, cutoff=0.5)
    return f" (did you mean {hit[0]!r}?)" if hit else f" (known: {', '.join(known)})"


def _typed(value, tp):
    """A TOML value in the type of a field: arrays as tuples, integers in float fields as
    floats; anything else as it is (the section's checks reject a wrong type)."""
    if isinstance(value, list):
        return tuple(value)
    if _float_field(tp) and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


def _key_of(message, table):
    """The key a check's message is about (its first word), if it is one of ``table``'s."""
    first = re.split(r"[\s=]", message, maxsplit=1)[0]
    return first if first in table else None


def _section(where, name, table, base):
    """The dataclass of section ``name`` from ``base`` with the TOML ``table`` applied."""
    cls = SECTIONS[name]
    if not isinstance(table, dict):
        raise DesignFileError(f"{where}: {name} must be a section [{name}], not {table!r}")
    hints = typing.get_type_hints(cls)
    known = [f.name for f in dataclasses.fields(cls) if f.init]
    changes = {}
    for key, value in table.items():
        if key not in known:
            raise DesignFileError(f"{where}: [{name}] unknown key {key!r}"
                                  + _closest(key, known))
        if isinstance(value, dict):
            raise DesignFileError(f"{where}: [{name}] {key} must be a value, not a table")
        changes[key] = _typed(value, hints[key])
    try:
        return dataclasses.replace(base, **changes)
    except (TypeError, ValueError) as exc:
        key = _key_of(str(exc), changes)
        raise DesignFileError(f"{where}: [{name}]{' ' + key if key else ''}: {exc}") from None


def loads(text, where="<design>", *, base_dir=None):
    """The :class:`DesignFile` of TOML ``text`` (``where`` names it in errors; a relative
    ``[plant] mjcf`` is taken from ``base_dir``)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise DesignFileError(f"{where}: not a TOML file: {exc}") from None
    name = data.pop("preset", "experiment")
    if name not in DESIGN_PRESETS:
        raise DesignFileError(f"{where}: preset = {name!r} must be one of "
                              f"{', '.join(map(repr, DESIGN_PRESETS))}")
    for key in data:
        if key not in SECTIONS:
            if isinstance(data[key], dict):
                raise DesignFileError(f"{where}: unknown section [{key}]"
                                      + _closest(key, SECTIONS))
            raise DesignFileError(f"{where}: unknown key {key!r} at the top level (known: "
                                  f"preset and the sections {', '.join(SECTIONS)})")
    start = preset(name)
    controller = _section(where, "controller", data.get("controller", {}), start.controller)
    if "name" not in data.get("controller", {}):
        controller = controller.replace(name=pathlib.Path(where).stem)
    core = _section(where, "core", data.get("core", {}), start.core)
    # the preset's board resolved for its own channels: start from the unresolved defaults
    board = _section(where, "board", data.get("board", {}), BoardConfig())
    plant = _section(where, "plant", data.get("plant", {}), start.plant)
    try:
        board = board.resolved(controller)
    except (TypeError, ValueError) as exc:
        key = _key_of(str(exc), dataclasses.asdict(board))
        raise DesignFileError(f"{where}: [board]{' ' + key if key else ''}: {exc}") from None
    _check_derived(where, controller, board)
    if plant.mjcf and base_dir is not None and not pathlib.Path(plant.mjcf).is_absolute():
        plant = dataclasses.replace(plant, mjcf=str(pathlib.Path(base_dir) / plant.mjcf))
    if plant.joints and len(plant.joints) != controller.channels:
        raise DesignFileError(f"{where}: [plant] joints: {len(plant.joints)} joints "
                              f"{list(plant.joints)} for {controller.channels} controller "
                              f"channel(s): allowed one joint per channel")
    return DesignFile(controller, core, board, plant, source=where)


def _check_derived(where, controller, board):
    """The checks that need the derived numbers (observer stability, fixed-point ranges, the
    tf table; the log's field formats): before anything is built."""
    try:
        design = derive(controller)
    except (TypeError, ValueError) as exc:
        key = _key_of(str(exc), controller.to_dict())
        raise DesignFileError(f"{where}: [controller]{' ' + key if key else ''}: "
                              f"{exc}") from None
    try:
        log_formats(design, board.log_variables, board.log_bits)
    except ValueError as exc:
        raise DesignFileError(f"{where}: [board] log_bits: {exc}") from None


def load(path):
    """The :class:`DesignFile` of the TOML file ``path``."""
    path = pathlib.Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise DesignFileError(f"{path}: no such design file") from None
    except OSError as exc:
        raise DesignFileError(f"{path}: cannot read it: {exc.strerror}") from None
    return loads(text, str(path), base_dir=path.parent)


# --- writing ----------------------------------------------------------------------------------

def _field_docs(cls):
    """``{field: description}`` from a numpydoc Members/Parameters section of ``cls``."""
    docs, names, text = {}, [], []
    lines = (cls.__doc__ or "").splitlines()

    def flush():
        if names and text:
            for n in names:
                docs.setdefault(n, " ".join(text).replace("``", ""))
    for line in lines:
        head = re.match(r"^    ([a-z_][a-z0-9_, ]*?)(?: : .*)?$", line)
        if head and not line.startswith("     "):
            flush()
            names, text = [n.strip() for n in head.group(1).split(",")], []
        elif line.startswith("        ") and names:
            text.append(line.strip())
        elif not line.strip():
            continue
        else:
            flush()
            names, text = [], []
    flush()
    return docs


def _toml_value(value):
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        text = repr(value)
        return text if math.isfinite(value) else "nan"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"no TOML spelling for {value!r}")


def dumps(design):
    """A complete, commented TOML text of ``design``: every key of every section with its
    value (a key whose default is computed, such as ``pwm_freq_hz``, as a comment)."""
    name = design.controller.name
    start = name if name in DESIGN_PRESETS else "experiment"
    out = [f"# ADRC design file (written from {design.source or 'a design'}).",
           "# Every key is optional: a key left out keeps the preset's value.",
           f"# Design hash (of [controller], [core], [board]): {design.hash}", "",
           f"preset = {_toml_value(start)}"]
    board = design.board
    # the board as the user would write it: resolved fields that are the rule's defaults
    # stay as the rule (sensor 'auto', adc_channels 0 .. channels - 1)
    auto = BoardConfig().resolved(design.controller)
    if board.sensor == auto.sensor and board.adc_channels == auto.adc_channels:
        board = dataclasses.replace(board, sensor="auto", adc_channels=None)
    sections = {"controller": design.controller, "core": design.core, "board": board,
                "plant": design.plant}
    for name, section in sections.items():
        docs = _field_docs(type(section))
        out += ["", f"[{name}]"]
        for f in dataclasses.fields(section):
            if not f.init:
                continue
            value = getattr(section, f.name)
            doc = docs.get(f.name, "")
            out += textwrap.wrap(doc, 98, initial_indent="# ", subsequent_indent="# ")
            if value is None:
                out.append(f"# {f.name} = (default: computed)")
            else:
                out.append(f"{f.name} = {_toml_value(value)}")
    return "\n".join(out) + "\n"


def dump(design, path):
    """Write :func:`dumps` of ``design`` to ``path``; returns the path."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(dumps(design))
    return path


# --- gains for a run-time-gains board ------------------------------------------------------

def gain_words(built, cfg):
    """The raw words of ``cfg``'s tick gains in the coefficient formats of the design
    ``built`` (:func:`gen.design.derive` of what the board was built from), in the order of
    the core's gain port (:class:`gen.design.Coefs`): ``[(name, raw), ...]``.

    Raises :class:`DesignFileError` when a gain does not fit its built format (a new gain
    more than the format's headroom above the built one).
    """
    gains = tick_gains(cfg)
    words = []
    for name, c in built.coefs.items():
        value = getattr(gains, name)
        raw = math.floor(value * 2.0 ** c.fmt.frac_bits + 0.5)
        if not 0 <= raw < (1 << c.fmt.width):
            largest = c.fmt.to_real((1 << c.fmt.width) - 1)
            raise DesignFileError(
                f"gain {name} = {value:.6g} does not fit the board's format {c.fmt} (built "
                f"for {c.value:.6g}): allowed 0 <= {name} <= {largest:.6g}")
        words.append((name, raw))
    return words


# --- command line -----------------------------------------------------------------------------

class _DesignFileArg(cli.ArgType):
    """``--design FILE``: the file is loaded and checked as the command line is parsed, so a
    bad file is one ``error: --design: FILE: [section] key: ...`` line and exit 2 before
    anything is built; the argument's value is the :class:`DesignFile`."""

    def convert(self, text):
        if not text.strip():
            raise ValueError(f"{self.name} is empty: allowed a design file (TOML)")
        path = pathlib.Path(text)
        if path.is_dir():
            raise ValueError(f"{self.name} = {text!r} is a directory, not a design file")
        if path.is_file() and path.stat().st_size == 0:
            raise ValueError(f"{self.name} = {text!r} is an empty file: a design file names at "
                             f"least its preset (python -m gen.design_file --dump FILE writes "
                             f"a complete one)")
        return load(path)

    def allowed(self):
        return "a design file (TOML; python -m gen.design_file --dump FILE writes one)"

    def bad_values(self, tmp):
        empty = tmp / "empty.toml"
        empty.write_text("")
        malformed = tmp / "malformed.toml"
        malformed.write_text("[controller\nwc = ")
        unknown = tmp / "unknown_key.toml"
        unknown.write_text("[controller]\nwcc = 450.0\n")
        out_of_range = tmp / "out_of_range.toml"
        out_of_range.write_text("[board]\nbaud = 0\n")
        return [str(tmp / "missing.toml"), str(empty), "", str(tmp), str(malformed),
                str(unknown), str(out_of_range)]

    def good_values(self, tmp):
        return [str(dump(preset("experiment"), tmp / "good.toml"))]


def add_design_arguments(parser, *, default_preset="experiment"):
    """Add ``--design FILE`` and ``--preset NAME`` (its short form) to ``parser`` (a
    :class:`gen.cli.Parser`), one or the other: the one way every command takes a design.

    ``default_preset`` is the design when neither is given (``None``: no design, e.g. the host
    tool, which asks the board). :func:`resolve_design` gives the :class:`DesignFile`.
    """
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--design", metavar="FILE", default=None, type=_DesignFileArg(),
                       help="design file ([controller], [core], [board], [plant])")
    default = f" (default {default_preset})" if default_preset else ""
    group.add_argument("--preset", default=None, type=cli.choice(*sorted(DESIGN_PRESETS)),
                       help=f"a preset design, the short form of --design{default}")
    parser.set_defaults(_default_preset=default_preset)
    return group


def resolve_design(args, *, overrides=()):
    """The :class:`DesignFile` that ``args`` (from :func:`add_design_arguments`) name, or
    ``None`` when neither is given and the parser has no default preset.

    ``overrides`` are ``(option, section, field, value)`` of command-line options that override
    the design (``("--channels", "controller", "channels", 3)``; a ``None`` value: not given).
    They are applied in order and recorded in the design's ``source`` (so in every output's
    :meth:`DesignFile.describe`); a design they make invalid is a :class:`gen.cli.UsageError`
    naming them."""
    design = getattr(args, "design", None)
    if design is None:
        name = getattr(args, "preset", None) or getattr(args, "_default_preset", "experiment")
        if name is None:
            return None
        design = preset(name)
    given = [(o, s, f, v) for o, s, f, v in overrides if v is not None]
    if not given:
        return design
    text = " ".join(f"{o} {_option_text(v)}" for o, _, _, v in given)
    with cli.usage_errors(f"{text} on {design.source}"):
        controller, core = design.controller, design.core
        for _, section, field, value in given:
            if section == "controller":
                controller = controller.replace(**{field: value})
            elif section == "core":
                core = dataclasses.replace(core, **{field: value})
        derive(controller)
        board = _reresolved(design.board, design.controller, controller)
        for _, section, field, value in given:
            if section == "board":
                board = dataclasses.replace(board, **{field: value})
        board = board.resolved(controller)
        log_formats(derive(controller), board.log_variables, board.log_bits)
    return design.replace(controller=controller, core=core, board=board,
                          source=f"{design.source} with {text}")


def _reresolved(board, before, after):
    """``board`` with its sensor and ADC channels back to "auto" when they are what
    :meth:`BoardConfig.resolved` chose for ``before``'s channels and ``after`` has others
    (a ``--channels`` override re-chooses them; ones a file set stay, and are checked)."""
    if before.channels == after.channels:
        return board
    auto = BoardConfig().resolved(before)
    if board.sensor == auto.sensor and board.adc_channels == auto.adc_channels:
        return dataclasses.replace(board, sensor="auto", adc_channels=None)
    return board


def _option_text(value):
    if isinstance(value, (list, tuple)):
        return ",".join(map(str, value))
    return f"{value:g}" if isinstance(value, float) else str(value)


def main(argv=None):
    """``python -m gen.design_file --preset NAME --dump FILE`` (or ``--design FILE --check``)."""
    return cli.run(build_parser(), _main, argv)


def build_parser():
    ap = cli.Parser(prog="python -m gen.design_file", description=__doc__.splitlines()[0])
    add_design_arguments(ap)
    ap.add_argument("--dump", metavar="FILE", default=None, type=cli.pattern(
        r"-|.*\.toml", "'-' (stdout) or a file path ending in .toml", "-", "my_rig.toml"),
                    help="write the design as a complete, commented TOML file ('-': stdout)")
    return ap


def _main(args):
    design = resolve_design(args)
    if args.dump == "-":
        sys.stdout.write(dumps(design))
    elif args.dump:
        print(f"wrote {dump(design, args.dump)} (design hash {design.hash})")
    else:
        print(f"{design.source}: design hash {design.hash}, {design.controller.channels} "
              f"channel(s), pipeline {design.core.pipeline}, sensor {design.board.sensor}, "
              f"{design.board.baud:g} baud")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
