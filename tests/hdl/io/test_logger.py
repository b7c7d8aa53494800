"""Logger (recording, readout, format shared with the host, memory budget). Expected values
come from the software model of the format (:func:`gen.fixed.requant`,
:meth:`LogLayout.pack`) and from the stimulus itself."""

import random

import pytest

from gen.config import preset
from gen.design import derive
from hdl.io.logger import M9K_BITS, Logger, log_layout, m9k_blocks
from tests.helpers.amaranth_run import run

DESIGN = derive(preset("experiment", channels=1))


def random_source(rng, layout):
    return {f.name: rng.randint(f.source.min_raw, f.source.max_raw) for f in layout.fields}


def record_and_read(layout, entries, *, strobes_before_arm=3, extra_strobes=5, rearm_at=None,
                    requantise=True):
    """Strobe ``entries`` (list of source dicts, stored ones without ``requantise``) into a
    Logger after an arm; read everything back. Returns (read words, count, full, recording)
    after the run."""
    dut = Logger(layout, requantise=requantise)
    words = []
    state = {}

    async def tb(ctx):
        # strobes before any arm are not recorded
        for _ in range(strobes_before_arm):
            ctx.set(dut.strobe, 1)
            await ctx.tick()
        ctx.set(dut.strobe, 0)
        ctx.set(dut.arm, 1)
        await ctx.tick()
        ctx.set(dut.arm, 0)
        for k, values in enumerate(entries + [entries[-1]] * extra_strobes):
            if rearm_at is not None and k == rearm_at:
                ctx.set(dut.arm, 1)
                await ctx.tick()
                ctx.set(dut.arm, 0)
            for name, raw in values.items():
                ctx.set(dut.values[name], raw)
            ctx.set(dut.strobe, 1)
            await ctx.tick()
            ctx.set(dut.strobe, 0)
            await ctx.tick()   # the core's valid is a one-cycle strobe per tick
        state.update(count=ctx.get(dut.count), full=ctx.get(dut.full),
                     recording=ctx.get(dut.recording))
        for addr in range(layout.depth):
            ctx.set(dut.read_addr, addr)
            await ctx.tick()
            words.append(ctx.get(dut.read_data))

    run(dut, tb)
    return words, state


def test_logger_records_depth_entries_and_reads_back():
    layout = log_layout(DESIGN, depth=37)
    rng = random.Random(1)
    entries = [random_source(rng, layout) for _ in range(layout.depth)]
    # the extremes must saturate or round exactly as the model says
    entries[0] = {f.name: f.source.max_raw for f in layout.fields}
    entries[1] = {f.name: f.source.min_raw for f in layout.fields}
    words, state = record_and_read(layout, entries)
    assert state == {"count": layout.depth, "full": 1, "recording": 0}
    for k, (word, values) in enumerate(zip(words, entries)):
        expected = layout.pack(layout.quantise(values))
        assert word.to_bytes(layout.entry_bytes, "big") == expected, k
    # host decode of the packed bytes gives the quantised values back
    payload = b"".join(w.to_bytes(layout.entry_bytes, "big") for w in words)
    decoded = layout.decode(payload, raw=True)
    assert decoded == [layout.quantise(v) for v in entries]


def test_logger_without_requantise_stores_values_as_given():
    """``requantise=False``: the values come in the stored formats (the board requantises them
    before its own registers) and are packed unchanged."""
    layout = log_layout(DESIGN, depth=9)
    rng = random.Random(4)
    stored = [{f.name: rng.randint(f.stored.min_raw, f.stored.max_raw) for f in layout.fields}
              for _ in range(layout.depth)]
    stored[0] = {f.name: f.stored.min_raw for f in layout.fields}
    words, _ = record_and_read(layout, stored, requantise=False)
    assert [w.to_bytes(layout.entry_bytes, "big") for w in words] == [
        layout.pack(v) for v in stored]


def test_logger_rearm_restarts_at_entry_zero():
    layout = log_layout(DESIGN, variables=("u", "ref"), depth=10)
    rng = random.Random(2)
    entries = [random_source(rng, layout) for _ in range(16)]
    words, state = record_and_read(layout, entries, extra_strobes=0, rearm_at=6)
    assert state["count"] == 10 and state["full"] == 1
    for k in range(10):
        expected = layout.pack(layout.quantise(entries[6 + k]))
        assert words[k].to_bytes(layout.entry_bytes, "big") == expected, k


def test_logger_partial_record_counts():
    layout = log_layout(DESIGN, depth=20)
    rng = random.Random(3)
    entries = [random_source(rng, layout) for _ in range(7)]
    _, state = record_and_read(layout, entries, extra_strobes=0)
    assert state == {"count": 7, "full": 0, "recording": 1}


def test_default_layout_is_the_papers_and_fits_m9k():
    layout = log_layout(DESIGN)
    assert layout.names == ("y", "z2", "z3", "u") and layout.depth == 2047
    # every field keeps at least the integer bits of its core format (no saturation in range)
    # and as many of its fraction bits as fit
    for f in layout.fields:
        src_int = f.source.int_bits if f.source.signed else f.source.int_bits + 1
        assert f.stored.width == 18 and f.stored.int_bits >= src_int
        assert f.stored.frac_bits == min(f.source.frac_bits, 18 - src_int)
    assert layout.width == 72 and layout.entry_bytes == 9
    assert layout.block_entries * layout.entry_bytes <= 255
    assert layout.blocks * layout.block_entries >= layout.depth
    # budget: the record must fit the blocks it is charged for, and no fewer blocks could hold it
    blocks = layout.m9k_blocks
    assert layout.memory_bits == 2047 * 72
    assert layout.memory_bits <= blocks * M9K_BITS
    assert (blocks - 1) * M9K_BITS < layout.memory_bits
    assert blocks <= 66


@pytest.mark.parametrize("width,depth", [(1, 1), (9, 1024), (16, 2047), (72, 2047), (37, 300)])
def test_m9k_blocks_by_brute_force(width, depth):
    # Independent: split into columns of each mode width and rows of each mode depth.
    modes = {1: 8192, 2: 4096, 4: 2048, 9: 1024, 18: 512, 36: 256}
    best = min(-(-width // w) * -(-depth // d) for w, d in modes.items())
    assert m9k_blocks(width, depth) == best


def test_decode_rejects_partial_entries():
    layout = log_layout(DESIGN, depth=4)
    with pytest.raises(ValueError, match=r"log payload of 10 bytes is not a whole number of "
                                         r"9-byte entries"):
        layout.decode(bytes(10))


def test_log_layout_bad_parameters():
    with pytest.raises(ValueError, match=r"variables entry 'q' must be one of y, ref, z1"):
        log_layout(DESIGN, variables=("y", "q"))
    with pytest.raises(ValueError, match=r"variables must be distinct, not \('y', 'y'\)"):
        log_layout(DESIGN, variables=("y", "y"))
    with pytest.raises(ValueError, match=r"bits = 12 cannot hold y \(SQ17.0: 17 integer bits"):
        log_layout(DESIGN, bits=12)
    with pytest.raises(ValueError, match=r"depth = 0 is out of range: allowed 1 <= depth <= 16384"):
        log_layout(DESIGN, depth=0)
    with pytest.raises(ValueError, match=r"channel = 1 is out of range: allowed 0 <= channel <= 0"):
        log_layout(DESIGN, channel=1)
    with pytest.raises(TypeError, match=r"layout must be a LogLayout, not 5"):
        Logger(5)
    with pytest.raises(TypeError, match=r"requantise must be a bool, not 0"):
        Logger(log_layout(DESIGN), requantise=0)


def test_logger_read_data_held_while_read_enable_low():
    """With ``read_en`` low the read data keeps the entry read last (the dispatcher sends an
    entry's bytes from it) while the address moves on."""
    layout = log_layout(DESIGN, depth=4)
    rng = random.Random(7)
    entries = [random_source(rng, layout) for _ in range(2)]
    dut = Logger(layout)
    seen = []

    async def tb(ctx):
        ctx.set(dut.arm, 1)
        await ctx.tick()
        ctx.set(dut.arm, 0)
        for raw in entries:
            for name, value in raw.items():
                ctx.set(dut.values[name], value)
            ctx.set(dut.strobe, 1)
            await ctx.tick()
            ctx.set(dut.strobe, 0)
        ctx.set(dut.read_addr, 0)
        await ctx.tick()
        first = ctx.get(dut.read_data)
        ctx.set(dut.read_en, 0)
        ctx.set(dut.read_addr, 1)
        await ctx.tick().repeat(3)
        seen.append((first, ctx.get(dut.read_data)))
        ctx.set(dut.read_en, 1)
        await ctx.tick()
        seen.append(ctx.get(dut.read_data))

    run(dut, tb)
    words = [layout.pack(layout.quantise(e)) for e in entries]
    (first, held), second = seen
    assert first.to_bytes(layout.entry_bytes, "big") == words[0]
    assert held == first
    assert second.to_bytes(layout.entry_bytes, "big") == words[1]
