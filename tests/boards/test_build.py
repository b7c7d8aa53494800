"""The vendor-tool-free build plan (``boards.build``): pins, clock constraint, files."""

import pathlib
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


def test_plan_sdc_constrains_the_io(plan_files):
    """Besides the 50 MHz clock: its uncertainty, and every other pin of the .qsf cut from
    timing in both directions (slow or asynchronous by design)."""
    sdc, qsf = plan_files["adrc_board.sdc"], plan_files["adrc_board.qsf"]
    clock = re.search(r'create_clock .*\[get_ports "([^"]+)"\]', sdc)[1]
    pins = set(_locations(qsf)) - {clock}
    assert len(pins) >= 10 and "derive_clock_uncertainty" in sdc
    cut_from = set(re.findall(r'set_false_path -from \[get_ports "(\S+)"\]', sdc))
    cut_to = set(re.findall(r'set_false_path -to \[get_ports "(\S+)"\]', sdc))
    assert cut_from == cut_to == pins


# The shape of a Quartus Prime timing analyser report (<name>.sta.rpt): the Fmax and setup
# summaries of each timing model (values invented for the test).
STA_REPORT = """\
+-------------------------------------------------------------------------------+
; Slow 1200mV 85C Model Fmax Summary                                            ;
+-----------+-----------------+---------------+------+
; Fmax      ; Restricted Fmax ; Clock Name    ; Note ;
+-----------+-----------------+---------------+------+
; 61.25 MHz ; 61.25 MHz       ; clk50_0__io   ;      ;
+-----------+-----------------+---------------+------+

+-------------------------------------------------+
; Slow 1200mV 85C Model Setup Summary             ;
+---------------+--------+---------------+
; Clock         ; Slack  ; End Point TNS ;
+---------------+--------+---------------+
; clk50_0__io   ; {slow} ; 0.000         ;
+---------------+--------+---------------+

+-------------------------------------------------------------------------------+
; Slow 1200mV 0C Model Fmax Summary                                             ;
+-----------+-----------------+---------------+------+
; Fmax      ; Restricted Fmax ; Clock Name    ; Note ;
+-----------+-----------------+---------------+------+
; 66.8 MHz  ; 66.8 MHz        ; clk50_0__io   ;      ;
+-----------+-----------------+---------------+------+

+-------------------------------------------------+
; Fast 1200mV 0C Model Setup Summary              ;
+---------------+--------+---------------+
; Clock         ; Slack  ; End Point TNS ;
+---------------+--------+---------------+
; clk50_0__io   ; 11.402 ; 0.000         ;
+---------------+--------+---------------+
"""


def test_sta_summary_of_a_canned_report():
    s = build.sta_summary(STA_REPORT.format(slow="3.674"))
    assert s["fmax_mhz"] == {"Slow 1200mV 85C Model": {"clk50_0__io": 61.25},
                             "Slow 1200mV 0C Model": {"clk50_0__io": 66.8}}
    assert s["worst_fmax_mhz"] == 61.25 and s["worst_setup_slack_ns"] == 3.674
    assert build.sta_summary("no tables")["worst_setup_slack_ns"] is None


@pytest.mark.parametrize("slow,rc", [("3.674", 0), ("-0.812", 1)])
def test_build_with_quartus_fails_on_negative_slack(tmp_path, monkeypatch, capsys, slow, rc):
    """With Quartus (stood in for: the plan's execution writes the report) the flow prints
    Fmax and the slack and fails on a negative slack."""
    from amaranth.build.plat import Platform
    from amaranth.build.run import BuildPlan

    def fake_execute(plan, root):
        (pathlib.Path(root) / "adrc_board.sta.rpt").write_text(STA_REPORT.format(slow=slow))
        return None
    monkeypatch.setattr(Platform, "has_required_tools", lambda self: True)
    monkeypatch.setattr(BuildPlan, "execute_local", fake_execute)
    assert build.main(["--out", str(tmp_path / "de0")]) == rc
    out = capsys.readouterr()
    assert f"worst setup slack {float(slow)} ns" in out.out and "Fmax 61.25 MHz" in out.out
    assert ("FAIL" in out.err) == (rc == 1)
