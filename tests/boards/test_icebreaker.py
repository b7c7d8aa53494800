"""The iCEBreaker board: pins on PMOD1A, the 48 us period at 12 MHz, and the open build to a
``.bin`` with timing met (slow: synthesis and place and route of the board)."""

import pathlib
import re

import pytest

from boards import build as build_cli
from boards.icebreaker import (
    EXT_ADC_PINS,
    HBRIDGE_PINS,
    TICK_CYCLES,
    ICEBreakerPlatform,
    ICEBreakerTop,
    build,
)
from gen.config import preset

#: PMOD1A position -> FPGA pin, from the iCEBreaker schematic (amaranth-boards' connector).
PMOD1A = {"1": "4", "2": "2", "3": "47", "4": "45", "7": "3", "8": "48", "9": "46", "10": "44"}


def _cfg(**changes):
    return preset("experiment", channels=1, clock_hz=12e6, **changes)


def test_the_period_is_576_cycles_at_12_mhz():
    assert _cfg().tick_cycles == TICK_CYCLES == 576


def test_pins_are_on_pmod1a_and_the_board_uart():
    plan = ICEBreakerPlatform().build(ICEBreakerTop(_cfg()), name="adrc_board",
                                      do_build=False)
    pins = dict(re.findall(r"set_io (\S+)__io (\S+)", plan.files["adrc_board.pcf"]))
    assert pins["ext_adc_0__cs"] == PMOD1A[EXT_ADC_PINS[0]]
    assert pins["ext_adc_0__clk"] == PMOD1A[EXT_ADC_PINS[1]]
    assert pins["ext_adc_0__cipo"] == PMOD1A[EXT_ADC_PINS[2]]
    assert [pins[f"hbridge_0__{s}"] for s in ("a", "b", "en")] == [PMOD1A[p]
                                                                   for p in HBRIDGE_PINS]
    assert (pins["uart_0__rx"], pins["uart_0__tx"]) == ("6", "9")
    assert "set_frequency clk12_0__io 12.0" in plan.files["adrc_board.pcf"]


def test_build_refuses_another_clock(build_root):
    with pytest.raises(ValueError, match=r"the iCEBreaker needs clock_hz = 1.2e\+07"):
        build(preset("experiment", channels=1), build_root / "icebreaker_bad")


# make soak, not make test: the open build is about 5 minutes of Yosys and nextpnr, which the
# round's 12-minute budget for make test does not hold; its pieces (platform, pins, clock
# check) run in make test above.
@pytest.mark.soak
def test_open_build_writes_the_bitstream_with_timing_met(build_root):
    """Yosys, nextpnr-ice40 and icepack (YoWASP) to adrc_board.bin; nextpnr meets 12 MHz."""
    res = build(_cfg(), build_root / "icebreaker")
    assert res["met"], res["fmax_mhz"]
    data = pathlib.Path(res["bin"]).read_bytes()
    # the iCE40 configuration preamble (Lattice TN1248), near the start of every image
    assert b"\x7e\xaa\x99\x7e" in data[:64]


def test_the_command_line_takes_the_icebreaker_build_with_its_defaults(monkeypatch, capsys):
    """``make bitstream BOARD=icebreaker`` (``boards.build --board icebreaker`` and nothing
    else) reaches the build; another sensor or channel count is one line, exit 2."""
    reached = []
    monkeypatch.setattr(build_cli, "_icebreaker", lambda args: reached.append(args) or 0)
    assert build_cli.main(["--board", "icebreaker"]) == 0 and len(reached) == 1
    for extra in (["--sensor", "onboard"], ["--channels", "3"]):
        with pytest.raises(SystemExit) as exc:
            build_cli.main(["--board", "icebreaker", *extra])
        assert exc.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "the iCEBreaker build has one channel" in err[0], err
    assert len(reached) == 1
