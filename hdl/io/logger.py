"""The experiment logger: a fixed number of ticks of chosen controller variables in on-chip RAM.

The paper's rig logged "interesting controller variables" for 2,047 ticks (98.26 ms) after each
new target and sent them to the host afterwards (section VI). :class:`Logger` does the same: a
START arms it, it then stores one entry per control tick (on the core's ``valid`` strobe) until
``depth`` entries are stored, and the dispatcher reads entries back through its read port.

Entry format
------------
An entry holds one *log field* per logged variable (default: the paper's y, z2, z3 and u of one
channel). Each field is the variable requantised (:func:`gen.fixed.requant`: round half up, then
saturate) from the core's format to a ``bits``-wide signed format that keeps the variable's
integer bits and as many fraction bits as fit (never more than the source has). Fields are packed
as an :class:`amaranth.lib.data.StructLayout`, first field in the least significant bits; on the
link an entry is ``ceil(width / 8)`` bytes, big-endian. :class:`LogLayout` is the one description
of this format, used by the gateware and by the host (:meth:`LogLayout.decode`).

Memory budget
-------------
An M9K block holds 9,216 bits (8,192 data + 1,024 parity bits, usable as data in the x9, x18
and x36 modes). The default 18-bit fields make a 72-bit entry: 2,047 x 72 = 147,384 bits, which
Quartus can put in 16 M9K (1024 x 9 mode: 8 blocks wide, 2 deep; 147,456 bits of capacity, 99.95 %
used): :func:`m9k_blocks`. 16-bit fields would need the same 16 blocks (2048 x 4 or 1024 x 8
modes), so the two extra bits per field are free.
"""

import dataclasses
import math

from amaranth import Module, Signal
from amaranth.lib import data, wiring
from amaranth.lib.memory import Memory
from amaranth.lib.wiring import In, Out

from gen.board import LOG_VARIABLES, BoardConfig, log_formats
from gen.checks import check_bool, check_int
from gen.fixed import Q, requant
from hdl._validating import validating
from hdl.fixedpoint import requant as hw_requant
from hdl.fixedpoint import shape_of

from .link_format import MAX_RESPONSE_PAYLOAD

__all__ = ["LOG_VARIABLES", "LogField", "LogLayout", "log_layout", "m9k_blocks", "Logger",
           "M9K_BITS", "M9K_MODES"]

# The board's defaults (y, z2, z3, u; 18 bits; channel 0; 2047 entries) have one home.
_BOARD = BoardConfig()
#: Bits per M9K block and its (depth, width) configurations (Cyclone IV handbook, M9K modes).
M9K_BITS = 9216
M9K_MODES = ((8192, 1), (4096, 2), (2048, 4), (1024, 9), (512, 18), (256, 36))


def m9k_blocks(width, depth):
    """Fewest M9K blocks for a ``depth`` x ``width`` single-port-write, single-port-read RAM."""
    check_int("width", width, 1, 4096)
    check_int("depth", depth, 1, 1 << 20)
    return min(math.ceil(width / w) * math.ceil(depth / d) for d, w in M9K_MODES)


@dataclasses.dataclass(frozen=True)
class LogField:
    """One logged variable: its name, the core's format (``source``) and the stored format."""
    name: str
    source: Q
    stored: Q


@dataclasses.dataclass(frozen=True)
class LogLayout:
    """The format of a log entry, shared by the gateware and the host.

    Members
    -------
    fields : tuple of LogField
    channel : int
        The core channel the variables are taken from.
    depth : int
        Entries per record (ticks after a START).
    """
    fields: tuple
    channel: int
    depth: int

    @property
    def names(self):
        return tuple(f.name for f in self.fields)

    @property
    def struct(self):
        """:class:`~amaranth.lib.data.StructLayout` of an entry (first field in the LSBs)."""
        return data.StructLayout({f.name: shape_of(f.stored) for f in self.fields})

    @property
    def width(self):
        return sum(f.stored.width for f in self.fields)

    @property
    def entry_bytes(self):
        return math.ceil(self.width / 8)

    @property
    def block_entries(self):
        """Entries per READ_LOG response (as many as fit its 255-byte payload)."""
        return MAX_RESPONSE_PAYLOAD // self.entry_bytes

    @property
    def blocks(self):
        return math.ceil(self.depth / self.block_entries)

    @property
    def memory_bits(self):
        return self.width * self.depth

    @property
    def m9k_blocks(self):
        return m9k_blocks(self.width, self.depth)

    def quantise(self, raw_values):
        """Software model of one entry: ``{name: stored raw}`` from ``{name: source raw}``."""
        return {f.name: requant(raw_values[f.name], f.source.frac_bits, f.stored)
                for f in self.fields}

    def pack(self, stored_raw):
        """Entry bytes (as sent on the link) from ``{name: stored raw}``."""
        word, offset = 0, 0
        for f in self.fields:
            word |= (stored_raw[f.name] & ((1 << f.stored.width) - 1)) << offset
            offset += f.stored.width
        return word.to_bytes(self.entry_bytes, "big")

    def decode(self, payload, *, raw=False):
        """Entries of a READ_LOG payload: a list of ``{name: value}`` (real units: counts, counts
        per tick, counts per tick squared, volts), or stored raw integers with ``raw``."""
        payload = bytes(payload)
        if len(payload) % self.entry_bytes:
            raise ValueError(f"log payload of {len(payload)} bytes is not a whole number of "
                             f"{self.entry_bytes}-byte entries")
        entries = []
        for k in range(0, len(payload), self.entry_bytes):
            word = int.from_bytes(payload[k:k + self.entry_bytes], "big")
            entry, offset = {}, 0
            for f in self.fields:
                value = (word >> offset) & ((1 << f.stored.width) - 1)
                if f.stored.signed and value >> (f.stored.width - 1):
                    value -= 1 << f.stored.width
                entry[f.name] = value if raw else f.stored.to_real(value)
                offset += f.stored.width
            entries.append(entry)
        return entries

    @classmethod
    def from_ident(cls, ident):
        """The layout a board describes in its IDENT response (:class:`~hdl.io.link_format.Ident`):
        a host decodes the board's log from it without the design."""
        formats = dict(ident.formats)
        fields = tuple(LogField(name, formats[name], stored)
                       for name, stored in ident.log_fields)
        return cls(fields, ident.log_channel, ident.log_depth)

    def describe(self):
        return {"channel": self.channel, "depth": self.depth, "width_bits": self.width,
                "entry_bytes": self.entry_bytes, "block_entries": self.block_entries,
                "memory_bits": self.memory_bits, "m9k_blocks": self.m9k_blocks,
                "fields": [{"name": f.name, "source": str(f.source), "stored": str(f.stored)}
                           for f in self.fields]}


def log_layout(design, *, variables=_BOARD.log_variables, bits=_BOARD.log_bits,
               channel=_BOARD.log_channel, depth=_BOARD.log_depth):
    """The :class:`LogLayout` for a core design (:func:`gen.design.derive`).

    Parameters
    ----------
    design : gen.design.Design
    variables : sequence of str
        Names from :data:`LOG_VARIABLES`, distinct; default the board's
        (:class:`gen.board.BoardConfig`: the paper's y, z2, z3, u; 18 bits; 2047 entries).
    bits : int
        Width of every stored field, 8 to 36. A field keeps its source's integer bits (so it
        never saturates within the core's worst-case range) and ``bits - int_bits`` fraction
        bits, at most the source's.
    channel : int
        Core channel to log, 0 to ``channels - 1``.
    depth : int
        Entries per record, 1 to 16384 (the paper: 2047).
    """
    cfg = design.cfg
    variables = tuple(variables)
    if not variables:
        raise ValueError("variables must name at least one of " + ", ".join(LOG_VARIABLES))
    for v in variables:
        if v not in LOG_VARIABLES:
            raise ValueError(f"variables entry {v!r} must be one of {', '.join(LOG_VARIABLES)}")
    if len(set(variables)) != len(variables):
        raise ValueError(f"variables must be distinct, not {variables!r}")
    check_int("bits", bits, 8, 36)
    check_int("channel", channel, 0, cfg.channels - 1)
    check_int("depth", depth, 1, 16384)
    fields = tuple(LogField(*f) for f in log_formats(design, variables, bits))
    return LogLayout(fields, channel, depth)


class Logger(wiring.Component):
    """Record ``layout.depth`` entries after each ``arm``; read them back by address.

    Parameters
    ----------
    layout : LogLayout
    requantise : bool
        Requantise ``values`` from the fields' source formats (default). ``False``: ``values``
        are already in the stored formats (``field.stored``; the caller requantised them, e.g.
        before a register of its own, which then holds the stored bits only).

    Members
    -------
    values : In(data.StructLayout)
        Source values, one member per field in its core format (``field.source``), or in its
        stored format without ``requantise``.
    strobe : In(1)
        One entry per strobe (the core's ``valid``) while recording.
    arm : In(1)
        Restart the record at entry 0 (a START); the next strobe writes entry 0.
    count : Out(range(depth + 1))
        Entries recorded since the last ``arm``.
    recording, full : Out(1)
        Armed and not yet full; a complete record is held.
    read_addr : In(range(depth)); read_en : In(1, init=1)
        Entry to read; ``read_data`` holds it one cycle after a cycle with ``read_en`` high,
        and keeps it while ``read_en`` is low (the block RAM's read enable: a reader can take
        the entry's bytes from the RAM's output register instead of a copy of its own).
    read_data : Out(layout.width)
        The packed entry (``layout.struct`` bits).
    """

    def __init__(self, layout, *, requantise=True):
        with validating(self):
            if not isinstance(layout, LogLayout):
                raise TypeError(f"layout must be a LogLayout, not {layout!r}")
            check_bool("requantise", requantise)
        self._layout = layout
        self._requantise = requantise
        super().__init__({
            "values": In(layout.struct if not requantise else data.StructLayout(
                {f.name: shape_of(f.source) for f in layout.fields})),
            "strobe": In(1),
            "arm": In(1),
            "count": Out(range(layout.depth + 1)),
            "recording": Out(1),
            "full": Out(1),
            "read_addr": In(range(layout.depth)),
            "read_en": In(1, init=1),
            "read_data": Out(layout.width),
        })

    @property
    def layout(self):
        return self._layout

    def elaborate(self, platform):
        m = Module()
        lay = self._layout
        m.submodules.memory = mem = Memory(shape=lay.width, depth=lay.depth, init=[])
        wr = mem.write_port()
        rd = mem.read_port()

        entry = Signal(lay.struct)
        for f in lay.fields:
            value = self.values[f.name]
            m.d.comb += entry[f.name].eq(
                hw_requant(value, f.source.frac_bits, f.stored) if self._requantise else value)

        m.d.comb += [wr.addr.eq(self.count), wr.data.eq(entry),
                     wr.en.eq(self.strobe & self.recording & ~self.arm),
                     rd.addr.eq(self.read_addr), rd.en.eq(self.read_en),
                     self.read_data.eq(rd.data),
                     self.full.eq(self.count == lay.depth)]
        with m.If(self.arm):
            m.d.sync += [self.count.eq(0), self.recording.eq(1)]
        with m.Elif(self.strobe & self.recording):
            m.d.sync += self.count.eq(self.count + 1)
            with m.If(self.count == lay.depth - 1):
                m.d.sync += self.recording.eq(0)
        return m
