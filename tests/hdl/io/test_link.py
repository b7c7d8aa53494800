"""Host-encoded frames through the gateware parser; gateware-framed responses through the host
decoder. Expected counters come from the host decoder (an independent implementation of the same
rules) and from the construction of each bad frame."""

import random
import struct

import pytest
from amaranth import Module
from amaranth.sim import Simulator

from boards.host import protocol
from hdl.io import link_format as fmt
from hdl.io.link import COUNTERS, FrameParser, ResponseFramer
from hdl.io.uart import UARTRx

TIMEOUT = 200  # cycles; bytes arrive every BYTE_GAP cycles, far inside it
BYTE_GAP = 3


def parse(events, *, ready=True):
    """Feed ``events`` (bytes, or ``("gap", cycles)``) to a parser; return requests and counters."""
    dut = FrameParser(timeout_cycles=TIMEOUT)
    requests = []
    counters = {}

    async def feed(ctx):
        for event in events:
            if isinstance(event, tuple):
                await ctx.tick().repeat(event[1])
                continue
            for byte in event:
                ctx.set(dut.rx.payload, byte)
                ctx.set(dut.rx.valid, 1)
                await ctx.tick()
                ctx.set(dut.rx.valid, 0)
                await ctx.tick().repeat(BYTE_GAP - 1)
        await ctx.tick().repeat(5)
        counters.update({name: ctx.get(getattr(dut, name)) for name in COUNTERS})

    async def sink(ctx):
        ctx.set(dut.request.ready, 1 if ready else 0)
        async for _, _, valid, payload in ctx.tick().sample(dut.request.valid, dut.request.payload):
            if valid and ready:
                n = payload.length
                requests.append((payload.command, bytes(payload.payload[i] for i in range(n))))

    sim = Simulator(dut)
    sim.add_clock(1e-6)
    sim.add_testbench(feed)
    sim.add_process(sink)
    sim.run()
    return requests, counters


def host_view(events):
    """What the host decoder (same rules) makes of the same byte/gap sequence."""
    decoder = protocol.FrameDecoder()
    frames = []
    for event in events:
        if isinstance(event, tuple):
            if event[1] >= TIMEOUT:
                decoder.timeout()
        else:
            frames += decoder.feed(event)
    return [(f.command, f.payload) for f in frames], decoder.counters


GOOD = [protocol.set_targets(1000, 30000, 65535), protocol.start(), protocol.read_status(),
        protocol.read_log(2046)]


def test_host_frames_parse_in_gateware():
    requests, counters = parse(GOOD)
    assert requests == [(fmt.Command.SET_TARGETS, struct.pack(">3H", 1000, 30000, 65535)),
                        (fmt.Command.START, b""), (fmt.Command.READ_STATUS, b""),
                        (fmt.Command.READ_LOG, struct.pack(">H", 2046))]
    assert counters["frames_ok"] == 4
    assert all(counters[name] == 0 for name in COUNTERS if name != "frames_ok")


def flip(frame, index, mask=0x01):
    b = bytearray(frame)
    b[index] ^= mask
    return bytes(b)


BAD = {
    # name: (bad bytes, events after it before the good frame, counter that must count it)
    "bad_crc": (flip(GOOD[0], -1), [], "crc_errors"),
    "corrupt_payload": (flip(GOOD[0], 5, 0x40), [], "crc_errors"),
    "wrong_length_good_crc": (protocol.encode_frame(fmt.Command.SET_TARGETS, bytes(4)), [],
                              "length_errors"),
    "length_too_long": (protocol.encode_frame(fmt.Command.READ_LOG, bytes(40)), [],
                        "length_errors"),
    "unknown_command": (protocol.encode_frame(0x7E, b"\x01\x02"), [], "unknown_commands"),
    "truncated": (GOOD[0][:5], [("gap", TIMEOUT + 10)], "timeouts"),
    "garbage": (bytes([0x00, 0x11, 0xFF, 0x5A]), [], "garbage_bytes"),
    "garbage_with_sync": (bytes([0x13, fmt.SYNC, 0x01, 0x06, 0x99]), [("gap", TIMEOUT + 10)],
                          "timeouts"),
}


@pytest.mark.parametrize("kind", BAD)
def test_bad_frame_dropped_counted_then_recovers(kind):
    bad, between, counter = BAD[kind]
    good = protocol.set_targets(7, 8, 9)
    events = [GOOD[1], bad, *between, good]
    requests, counters = parse(events)
    # Never acted on: only the two good frames come out, the one after the bad one included.
    assert requests == [(fmt.Command.START, b""),
                        (fmt.Command.SET_TARGETS, struct.pack(">3H", 7, 8, 9))]
    assert counters[counter] >= 1
    assert counters["frames_ok"] == 2
    host_frames, host_counters = host_view(events)
    assert host_frames == requests
    assert {k: counters[k] for k in host_counters} == host_counters


def test_random_noise_never_yields_a_request():
    rng = random.Random(1)
    noise = bytes(rng.randrange(256) for _ in range(300))
    events = [noise, ("gap", TIMEOUT + 10), GOOD[2]]
    requests, counters = parse(events)
    host_frames, host_counters = host_view(events)
    assert requests == host_frames
    assert requests[-1] == (fmt.Command.READ_STATUS, b"")
    assert {k: counters[k] for k in host_counters} == host_counters


def test_unaccepted_request_counts_overrun():
    # With ready low the first request stays pending; the second one replaces it.
    _, counters = parse(GOOD[1:3], ready=False)
    assert counters["overruns"] == 1 and counters["frames_ok"] == 2


def test_uart_to_parser_end_to_end():
    clk_hz, baud = 50e6, 1_000_000
    m = Module()
    m.submodules.rx = rx = UARTRx(clk_freq_hz=clk_hz, baud=baud)
    m.submodules.parser = parser = FrameParser(timeout_cycles=50_000)
    m.d.comb += [parser.rx.payload.eq(rx.data.payload), parser.rx.valid.eq(rx.data.valid),
                 rx.data.ready.eq(parser.rx.ready)]
    frame = protocol.set_targets(0x1234, 0x5678, 0x9ABC)
    got = []

    async def line(ctx):
        for byte in frame:
            for level in [0] + [(byte >> i) & 1 for i in range(8)] + [1]:
                ctx.set(rx.rx, level)
                await ctx.tick().repeat(rx.divider)
        await ctx.tick().repeat(20)
        got.append(ctx.get(parser.request.payload.command))
        got.append(ctx.get(parser.request.valid))

    sim = Simulator(m)
    sim.add_clock(1 / clk_hz)
    sim.add_testbench(line)
    sim.run()
    assert got == [fmt.Command.SET_TARGETS, 1]


@pytest.mark.parametrize("payload", [b"", bytes(fmt.STATUS_LENGTH), bytes(range(64))])
def test_response_framer_decodes_on_host(payload):
    dut = ResponseFramer()
    command = fmt.Command.READ_LOG | fmt.RESPONSE_FLAG
    out = bytearray()
    rng = random.Random(len(payload))

    async def source(ctx):
        ctx.set(dut.header.payload.command, command)
        ctx.set(dut.header.payload.length, len(payload))
        ctx.set(dut.header.valid, 1)
        await ctx.tick().until(dut.header.ready)
        ctx.set(dut.header.valid, 0)
        for byte in payload:
            ctx.set(dut.payload.payload, byte)
            ctx.set(dut.payload.valid, 1)
            await ctx.tick().until(dut.payload.ready)
        ctx.set(dut.payload.valid, 0)

    async def sink(ctx):
        idle = 0
        while idle < 50:
            # A stalling consumer (like a UART TX) must not lose or repeat bytes.
            ready = rng.random() < 0.5
            ctx.set(dut.tx.ready, ready)
            valid, byte = ctx.get(dut.tx.valid), ctx.get(dut.tx.payload)
            await ctx.tick()
            if valid and ready:
                out.append(byte)
                idle = 0
            else:
                idle += 1

    sim = Simulator(dut)
    sim.add_clock(1e-6)
    sim.add_testbench(source)
    sim.add_testbench(sink)
    sim.run()
    assert bytes(out) == protocol.encode_frame(command, payload)
    decoder = protocol.FrameDecoder(max_payload=255, requests=False)
    assert decoder.feed(out) == [protocol.Frame(command, payload)]


def test_decode_status_roundtrip():
    values = list(range(1, len(fmt.STATUS_FIELDS) + 1))
    frame = protocol.Frame(fmt.Command.READ_STATUS | fmt.RESPONSE_FLAG,
                           struct.pack(f">{len(values)}H", *values))
    assert protocol.decode_status(frame) == dict(zip(fmt.STATUS_FIELDS, values))


def test_crc_is_the_catalog_ccitt_false():
    # CRC-16/CCITT-FALSE check value from the reveng catalogue: "123456789" -> 0x29B1.
    assert protocol.crc16(b"123456789") == 0x29B1


def test_parser_bad_parameters():
    with pytest.raises(ValueError, match=r"timeout_cycles = 8 is out of range: allowed "
                                         r"16 <= timeout_cycles <= 16777216"):
        FrameParser(timeout_cycles=8)
    with pytest.raises(ValueError,
                       match=r"max_payload = 4 is out of range: allowed 6 <= max_payload <= 32"):
        FrameParser(timeout_cycles=100, max_payload=4)
    with pytest.raises(TypeError, match=r"timeout_cycles must be an integer, not 1.5"):
        FrameParser(timeout_cycles=1.5)


def test_host_encoder_bad_arguments():
    with pytest.raises(ValueError, match=r"target must be in range \[0, 65535\], not 70000"):
        protocol.set_targets(1, 2, 70000)
    with pytest.raises(ValueError, match=r"set_targets needs 3 targets, not 2"):
        protocol.set_targets(1, 2)
