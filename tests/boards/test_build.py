"""The vendor-tool-free build plan (``boards.build``): pins, clock constraint, files."""

import re

import pytest

from boards import build
from boards.build import make_plan
from boards.de0_nano import EXT_ADC_PINS, HBRIDGE_PINS, UART_PINS
from gen.config import preset
from tests.helpers.de0_nano_pins import CLOCK_50, GPIO_0, GPIO_0_IN, LED, header_40

CFG = preset("experiment", channels=1)


@pytest.fixture(scope="module")
def plan_files():
    plan, _ = make_plan(CFG)
    return plan.files


def _locations(qsf):
    return dict(re.findall(r'set_location_assignment -to "(\S+)" PIN_(\w+)', qsf))


def test_plan_pins(plan_files):
    qsf = next(v for k, v in plan_files.items() if k.endswith(".qsf"))
    loc = _locations(qsf)
    header = header_40(GPIO_0, GPIO_0_IN)
    by_port = {port: pin for port, pin in loc.items()}

    def pin_of(fragment):
        hits = [pin for port, pin in by_port.items() if fragment in port]
        assert len(hits) == 1, (fragment, hits)
        return hits[0]

    assert pin_of("uart_0__rx") == header[UART_PINS[0]]
    assert pin_of("uart_0__tx") == header[UART_PINS[1]]
    cs, clk, cipo = EXT_ADC_PINS
    assert pin_of("ext_adc_0__cs") == header[cs]
    assert pin_of("ext_adc_0__clk") == header[clk]
    assert pin_of("ext_adc_0__cipo") == header[cipo]
    a, b, en = HBRIDGE_PINS[0]
    assert (pin_of("hbridge_0__a"), pin_of("hbridge_0__b"), pin_of("hbridge_0__en")) == (
        header[a], header[b], header[en])
    assert not any("hbridge_1" in port for port in loc)   # one channel: one bridge
    assert {pin_of(f"led_{k}__io") for k in range(8)} == set(LED)
    assert CLOCK_50 in loc.values()
    assert "EP4CE22F17C6" in qsf


def test_plan_sdc_clock(plan_files):
    qsf = next(v for k, v in plan_files.items() if k.endswith(".qsf"))
    sdc = next(v for k, v in plan_files.items() if k.endswith(".sdc"))
    clk_port = next(port for port, pin in _locations(qsf).items() if pin == CLOCK_50)
    assert re.search(rf'create_clock .*-period 20(\.0+)? \[get_ports "{clk_port}"\]', sdc)


def test_plan_has_verilog_and_script(plan_files):
    names = set(plan_files)
    assert {"adrc_board.v", "adrc_board.qsf", "adrc_board.sdc"} <= names
    assert any(n.startswith("build_adrc_board") for n in names)
    assert "module adrc_board" in plan_files["adrc_board.v"]


def test_build_without_quartus_writes_project(tmp_path, monkeypatch, capsys):
    for var in ("AMARANTH_ENV_QUARTUS", "QUARTUS_MAP"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("PATH", "/usr/bin:/bin")
    rc = build.main(["--out", str(tmp_path / "de0")])
    assert rc == 0
    text = capsys.readouterr().out
    assert "Quartus is needed" in text
    for name in ("adrc_board.v", "adrc_board.qsf", "adrc_board.sdc", "adrc_board_plan.zip"):
        assert (tmp_path / "de0" / name).exists(), name
