"""The dispatcher (``hdl.io.dispatch``): parser -> dispatcher -> framer, driven with host
frames (good and bad)."""

import random

import pytest
from amaranth import Module
from amaranth.lib import wiring
from amaranth.sim import Simulator

from boards.host import protocol
from gen.config import preset
from gen.design import derive
from hdl.board import board_ident
from hdl.io import link_format as fmt
from hdl.io.dispatch import Dispatcher
from hdl.io.link import COUNTERS, FrameParser, ResponseFramer
from hdl.io.logger import log_layout

CFG = preset("experiment", channels=1)


def dispatch_run(frames, *, gain_count=0, gain_bits=32, safe=False, status_values=None,
                 log_words=None, depth=40, gap=400, ident=bytes([fmt.LINK_FORMAT_VERSION])):
    """Feed host frames (or ("gap", n)) into parser+dispatcher+framer; return the bytes out,
    the action strobes seen and the parser counters."""
    layout = log_layout(derive(CFG), depth=depth)
    m = Module()
    m.submodules.parser = parser = FrameParser(timeout_cycles=200)
    m.submodules.disp = disp = Dispatcher(channels=1, layout=layout, gain_count=gain_count,
                                          gain_bits=gain_bits, ident=ident)
    m.submodules.framer = framer = ResponseFramer()
    wiring.connect(m, parser.request, disp.request)
    wiring.connect(m, disp.header, framer.header)
    wiring.connect(m, disp.payload, framer.payload)
    out = bytearray()
    actions = []
    counters = {}
    status_values = status_values or {}
    log_words = log_words or {}

    async def feed(ctx):
        ctx.set(disp.safe, int(safe))
        for name, value in status_values.items():
            ctx.set(getattr(disp, name), value)
        for event in frames:
            if isinstance(event, tuple):
                await ctx.tick().repeat(event[1])
                continue
            for byte in event:
                ctx.set(parser.rx.payload, byte)
                ctx.set(parser.rx.valid, 1)
                await ctx.tick()
                ctx.set(parser.rx.valid, 0)
                await ctx.tick().repeat(2)
            await ctx.tick().repeat(gap)
        counters.update({name: ctx.get(getattr(parser, name)) for name in COUNTERS})

    async def sink(ctx):
        ctx.set(framer.tx.ready, 1)
        async for (_, _, valid, byte, start, clear, gw, gi, gv, target, addr,
                   read) in ctx.tick().sample(
                framer.tx.valid, framer.tx.payload, disp.start, disp.clear_faults,
                disp.gain_write, disp.gain_index, disp.gain_value, disp.targets[0],
                disp.log_addr, disp.log_read):
            if valid:
                out.append(byte)
            if start:
                actions.append(("start", target))
            if clear:
                actions.append(("clear",))
            if gw:
                actions.append(("gain", gi, gv))
            # the logger's read port: one cycle of latency, held while the read enable is low
            if read:
                ctx.set(disp.log_data, log_words.get(addr, 0))

    sim = Simulator(m)
    sim.add_clock(1e-6)
    sim.add_testbench(feed)
    sim.add_process(sink)
    sim.run()
    dec = protocol.FrameDecoder(max_payload=255, requests=False)
    return dec.feed(out), actions, counters, layout


def test_dispatch_actions_and_results():
    frames = [protocol.set_targets(40000, 5, 6), protocol.start(), protocol.clear_faults(),
              protocol.load_gains(0, 7)]
    got, actions, counters, _ = dispatch_run(frames)
    assert [protocol.decode_result(f, c) for f, c in zip(got, (
        fmt.Command.SET_TARGETS, fmt.Command.START, fmt.Command.CLEAR_FAULTS,
        fmt.Command.LOAD_GAINS))] == [fmt.Result.OK, fmt.Result.OK, fmt.Result.OK,
                                      fmt.Result.UNSUPPORTED]
    assert actions == [("start", 40000), ("clear",)]
    assert counters["frames_ok"] == 4


def test_dispatch_start_refused_while_safe():
    got, actions, _, _ = dispatch_run([protocol.start()], safe=True)
    assert protocol.decode_result(got[0], fmt.Command.START) == fmt.Result.FAULT
    assert actions == []


def test_dispatch_gain_writes():
    frames = [protocol.load_gains(2, 0xDEADBEEF), protocol.load_gains(3, 1)]
    got, actions, _, _ = dispatch_run(frames, gain_count=3)
    assert [protocol.decode_result(f, fmt.Command.LOAD_GAINS) for f in got] == [
        fmt.Result.OK, fmt.Result.BAD_ARGUMENT]
    assert actions == [("gain", 2, 0xDEADBEEF)]


def test_dispatch_gain_wider_than_register_refused():
    """With 18-bit gain registers a 32-bit value is refused (BAD_ARGUMENT), never truncated."""
    frames = [protocol.load_gains(1, 1 << 18), protocol.load_gains(1, (1 << 18) - 1)]
    got, actions, _, _ = dispatch_run(frames, gain_count=7, gain_bits=18)
    assert [protocol.decode_result(f, fmt.Command.LOAD_GAINS) for f in got] == [
        fmt.Result.BAD_ARGUMENT, fmt.Result.OK]
    assert actions == [("gain", 1, (1 << 18) - 1)]


def test_dispatch_status_snapshot():
    rng = random.Random(3)
    values = {name: rng.randrange(65536) for name in fmt.STATUS_FIELDS
              if name not in COUNTERS}
    got, _, counters, _ = dispatch_run([protocol.read_status()], status_values=values)
    status = protocol.decode_status(got[0])
    assert {k: status[k] for k in values} == values


def test_dispatch_ident_answers_the_board_description_between_other_requests():
    """IDENT answers the constant bytes it was built with (here a whole board's
    :class:`~hdl.io.link_format.Ident`), and the requests around it are served as before."""
    ident = board_ident(CFG)
    frames = [protocol.read_status(), protocol.ident(), protocol.start(), protocol.ident()]
    got, actions, counters, _ = dispatch_run(frames, ident=ident.encode(), gap=800)
    assert [f.command & 0x7F for f in got] == [fmt.Command.READ_STATUS, fmt.Command.IDENT,
                                               fmt.Command.START, fmt.Command.IDENT]
    assert protocol.decode_ident(got[1]) == ident == protocol.decode_ident(got[3])
    assert actions == [("start", 0)]
    assert counters["frames_ok"] == 4
    # one byte: a board that says only its link format
    got, _, _, _ = dispatch_run([protocol.ident()])
    assert got[0].payload == bytes([fmt.LINK_FORMAT_VERSION])


def test_ident_payload_round_trips_and_refuses_another_version():
    ident = board_ident(preset("simulation"))
    payload = ident.encode()
    assert fmt.Ident.decode(payload) == ident
    assert ident.channels == 3 and ident.log_depth == 2047 and not ident.runtime_gains
    with pytest.raises(ValueError, match=r"the board speaks link format 9; this host reads "
                                         r"version 1"):
        fmt.Ident.decode(bytes([9]) + payload[1:])
    with pytest.raises(ValueError, match=r"IDENT payload of \d+ bytes: 4 log fields need"):
        fmt.Ident.decode(payload[:-1])


def test_dispatch_log_blocks():
    depth = 40
    layout = log_layout(derive(CFG), depth=depth)
    rng = random.Random(5)
    words = {a: rng.getrandbits(layout.width) for a in range(depth)}
    E = layout.block_entries
    blocks = [0, 1, 2, 7]
    got, _, _, layout = dispatch_run([protocol.read_log(b) for b in blocks], log_words=words,
                                     depth=depth, gap=3000)
    for block, frame in zip(blocks, got):
        addrs = range(block * E, min(depth, (block + 1) * E))
        expected = b"".join(words[a].to_bytes(layout.entry_bytes, "big") for a in addrs)
        assert protocol.decode_log_block(frame) == expected, block
    assert len(got) == len(blocks)
    assert protocol.decode_log_block(got[-1]) == b""   # past the end: an empty block


def test_dispatch_bad_frames_never_act():
    good = protocol.start()
    bad_crc = bytearray(protocol.set_targets(1, 2, 3))
    bad_crc[6] ^= 0x10
    frames = [bytes(bad_crc), protocol.encode_frame(0x7E, b""),
              protocol.encode_frame(fmt.Command.START, b"\x00"),   # wrong length, good CRC
              protocol.set_targets(1, 2, 3)[:4], ("gap", 300), good]
    got, actions, counters, _ = dispatch_run(frames)
    assert [f.command for f in got] == [fmt.Command.START | fmt.RESPONSE_FLAG]
    assert actions == [("start", 0)]    # targets never set: the corrupt SET_TARGETS was dropped
    expected = protocol.FrameDecoder()
    for event in frames:
        if isinstance(event, tuple):
            expected.timeout()
        else:
            expected.feed(event)
    assert {k: counters[k] for k in expected.counters} == expected.counters


def test_dispatcher_bad_parameters():
    layout = log_layout(derive(CFG))
    with pytest.raises(ValueError,
                       match=r"channels = 4 is out of range: allowed 1 <= channels <= 3"):
        Dispatcher(channels=4, layout=layout)
    with pytest.raises(TypeError, match=r"layout must be a LogLayout, not 3"):
        Dispatcher(layout=3)
    with pytest.raises(ValueError,
                       match=r"gain_count = 256 is out of range: allowed 0 <= gain_count <= 255"):
        Dispatcher(layout=layout, gain_count=256)
