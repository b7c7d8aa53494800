"""The fixed DE0-Nano platform (``boards.de0_nano``) against Terasic's pin list
(``tests/helpers/de0_nano_pins.py``, with its source), and a vendor-tool-free build plan.
"""

import re

import pytest
from amaranth import Module, Signal
from amaranth.build.dsl import Subsignal as Subsignal_t
from amaranth.lib import io, wiring

from boards.de0_nano import EXT_ADC_PINS, HBRIDGE_PINS, UART_PINS, DE0NanoPlatform
from tests.helpers.de0_nano_pins import (
    ADC,
    CLOCK_50,
    GPIO_0,
    GPIO_0_IN,
    GPIO_1,
    GPIO_1_IN,
    GPIO_2,
    GPIO_2_IN,
    LED,
    POWER_PINS_40,
    header_40,
)


def connector(platform, number):
    return platform.connectors["gpio", number]


def resource_pins(platform, name, number):
    """``{subsignal: [FPGA pins]}`` of a resource, connector references resolved."""
    res = platform.lookup(name, number)
    out = {}
    for sub in res.ios:
        if isinstance(sub, Subsignal_t):
            pins = sub.ios[0]
            names = []
            for pin in pins.names:
                if ":" in pin:
                    conn, conn_pin = pin.split(":")
                    cname, cnum = conn.rsplit("_", 1)
                    names.append(connector(platform, int(cnum)).mapping[conn_pin])
                else:
                    names.append(pin)
            out[sub.name] = names
    return out


@pytest.fixture(scope="module")
def platform():
    return DE0NanoPlatform()


# --- connectors -----------------------------------------------------------------------------------


@pytest.mark.parametrize("number, count", [(0, 36), (1, 36), (2, 16)])
def test_connector_pin_count(platform, number, count):
    # 36 = 34 GPIO + 2 input-only per 40-pin header; 16 = 13 GPIO + 3 input-only on the 2x13.
    assert len(connector(platform, number)) == count


@pytest.mark.parametrize("number, gpio, gpio_in", [(0, GPIO_0, GPIO_0_IN), (1, GPIO_1, GPIO_1_IN)])
def test_40_pin_headers_match_terasic(platform, number, gpio, gpio_in):
    assert dict(connector(platform, number).mapping) == header_40(gpio, gpio_in)


def test_gpio2_pins_match_terasic(platform):
    # Header positions of the 2x13 header are kept as amaranth-boards has them (not verified
    # against the manual's figure); the set of FPGA pins is checked against Terasic's list.
    mapping = connector(platform, 2).mapping
    assert sorted(mapping.values()) == sorted(GPIO_2 + GPIO_2_IN)
    assert all(re.fullmatch(r"[A-T][0-9]{1,2}", pin) for pin in mapping.values())


def test_upstream_connectors_are_indeed_broken():
    # Guards the reason for the override: if upstream fixes it, this fails and the fix can go.
    from amaranth_boards.de0nano import DE0NanoPlatform as Upstream
    bad = [pin for c in Upstream.connectors for pin in c.mapping.values()
           if not re.fullmatch(r"[A-T][0-9]{1,2}", pin)]
    assert bad


def test_no_fpga_pin_used_twice(platform):
    pins = [p for c in platform.connectors.values() for p in c.mapping.values()]
    assert len(pins) == len(set(pins))


# --- resources ------------------------------------------------------------------------------------


def test_clock_and_leds(platform):
    clk = platform.lookup("clk50", 0)
    assert clk.ios[0].names == [CLOCK_50]
    assert clk.clock.frequency == 50e6
    for i, pin in enumerate(LED):
        assert platform.lookup("led", i).ios[0].names == [pin]


def test_onboard_adc_pins(platform):
    pins = resource_pins(platform, "spi_adc", 0)
    assert pins == {"cs": [ADC["ADC_CS_N"]], "clk": [ADC["ADC_SCLK"]],
                    "copi": [ADC["ADC_SADDR"]], "cipo": [ADC["ADC_SDAT"]]}
    res = platform.lookup("spi_adc", 0)
    dirs = {s.name: s.ios[0].dir for s in res.ios if isinstance(s, Subsignal_t)}
    assert dirs["copi"] == "o" and dirs["cipo"] == "i"


def test_uart_pins(platform):
    expected = header_40(GPIO_0, GPIO_0_IN)
    assert resource_pins(platform, "uart", 0) == {"rx": [expected[UART_PINS[0]]],
                                                  "tx": [expected[UART_PINS[1]]]}
    # RX sits on an input-only pin, TX must not.
    assert expected[UART_PINS[0]] in GPIO_0_IN and expected[UART_PINS[1]] in GPIO_0


def test_ext_adc_pins(platform):
    expected = header_40(GPIO_0, GPIO_0_IN)
    cs, clk, cipo = EXT_ADC_PINS
    assert resource_pins(platform, "ext_adc", 0) == {
        "cs": [expected[cs]], "clk": [expected[clk]], "cipo": [expected[cipo]]}
    assert expected[cs] in GPIO_0 and expected[clk] in GPIO_0


@pytest.mark.parametrize("channel", range(3))
def test_hbridge_pins(platform, channel):
    expected = header_40(GPIO_0, GPIO_0_IN)
    a, b, en = HBRIDGE_PINS[channel]
    assert resource_pins(platform, "hbridge", channel) == {
        "a": [expected[a]], "b": [expected[b]], "en": [expected[en]]}
    # Outputs need bidirectional pins, not the input-only ones.
    assert {expected[a], expected[b], expected[en]} <= set(GPIO_0)


def test_header_pins_not_shared(platform):
    used = [UART_PINS, EXT_ADC_PINS, *HBRIDGE_PINS]
    flat = [p for group in used for p in group]
    assert len(flat) == len(set(flat))
    assert not {int(p) for p in flat} & POWER_PINS_40


# --- build plan -----------------------------------------------------------------------------------


class _Top(wiring.Component):
    """Blinks LED 0, echoes UART RX to TX and toggles H-bridge 0 gate ``a``."""

    def __init__(self):
        super().__init__({})

    def elaborate(self, platform):
        m = Module()

        m.submodules.led = led = io.Buffer("o", platform.request("led", 0, dir="-"))
        uart = platform.request("uart", 0, dir="-")
        m.submodules.rx = rx = io.Buffer("i", uart.rx)
        m.submodules.tx = tx = io.Buffer("o", uart.tx)
        m.submodules.gate_a = gate_a = io.Buffer("o", platform.request("hbridge", 0, dir="-").a)
        count = Signal(24)
        m.d.sync += count.eq(count + 1)
        m.d.comb += [led.o.eq(count[-1]), tx.o.eq(rx.i), gate_a.o.eq(count[10])]
        adc = platform.request("spi_adc", 0, dir="-")
        m.submodules.adc_copi = copi = io.Buffer("o", adc.copi)
        m.submodules.adc_cipo = cipo = io.Buffer("i", adc.cipo)
        m.d.comb += copi.o.eq(cipo.i)
        return m


def test_build_plan_without_quartus(platform):
    plan = platform.build(_Top(), name="top", do_build=False)
    qsf, sdc = plan.files["top.qsf"], plan.files["top.sdc"]
    locations = dict(re.findall(r'set_location_assignment -to "(\S+)" PIN_(\w+)', qsf))
    pins = set(locations.values())
    expected_header = header_40(GPIO_0, GPIO_0_IN)
    assert CLOCK_50 in pins
    assert LED[0] in pins
    assert expected_header[UART_PINS[0]] in pins and expected_header[UART_PINS[1]] in pins
    assert expected_header[HBRIDGE_PINS[0][0]] in pins
    assert {ADC["ADC_SADDR"], ADC["ADC_SDAT"]} <= pins
    # The ADC DIN port is driven by the FPGA: its location must be B10.
    copi_port = next(port for port, pin in locations.items() if "copi" in port)
    assert locations[copi_port] == ADC["ADC_SADDR"]
    assert "EP4CE22F17C6" in qsf
    # 50 MHz = 20 ns period on the clock pin.
    clk_port = next(port for port, pin in locations.items() if pin == CLOCK_50)
    assert re.search(rf'create_clock .*-period 20(\.0+)? \[get_ports "{clk_port}"\]', sdc)
