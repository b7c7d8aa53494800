"""Terasic's DE0-Nano pin list, typed independently of amaranth-boards.

Source of the expected pins: Terasic's DE0-Nano pin list as emitted by the Terasic System Builder
(DE0-Nano User Manual, chapter 3 pin tables), in the form of Sahand Kashani-Akhavan's
``pin_assignment_DE0_Nano_*.tcl`` scripts ("from Terasic documentation", rev. 1.3, 2015), which
list e.g. ``set_location_assignment PIN_B10 -to ADC_SADDR`` and ``PIN_A9 -to ADC_SDAT``. The
40-pin header layout (JP1/JP3 pin 1 = GPIO_x_IN0, pin 3 = GPIO_x_IN1, pins 11/12 = 5 V/GND,
pins 29/30 = 3.3 V/GND, all other positions GPIO_x[0..33] in ascending order) is the user manual's
header figure. The tables below are typed from that list, not from amaranth-boards.
"""




CLOCK_50 = "R8"


LED = ["A15", "A13", "B13", "A11", "D1", "F3", "B1", "L3"]


ADC = {"ADC_CS_N": "A10", "ADC_SADDR": "B10", "ADC_SCLK": "B14", "ADC_SDAT": "A9"}


GPIO_0 = ("D3 C3 A2 A3 B3 B4 A4 B5 A5 D5 B6 A6 B7 D6 A7 C6 C8 E6 E7 D8 E8 F8 F9 E9 "
          "C9 D9 E11 E10 C11 B11 A12 D11 D12 B12").split()


GPIO_0_IN = ["A8", "B8"]


GPIO_1 = ("F13 T15 T14 T13 R13 T12 R12 T11 T10 R11 P11 R10 N12 P9 N9 N11 L16 K16 R16 L15 "
          "P15 P16 R14 N16 N15 P14 L14 N14 M10 L13 J16 K15 J13 J14").split()


GPIO_1_IN = ["T9", "R9"]


GPIO_2 = "A14 B16 C14 C16 C15 D16 D15 D14 F15 F16 F14 G16 G15".split()


GPIO_2_IN = ["E15", "E16", "M16"]


POWER_PINS_40 = {11, 12, 29, 30}


def header_40(gpio, gpio_in):
    """Expected ``{header pin: FPGA pin}`` of a 40-pin DE0-Nano header (user manual layout)."""
    mapping = {"1": gpio_in[0], "3": gpio_in[1]}
    free = [p for p in range(1, 41) if p not in POWER_PINS_40 and p not in (1, 3)]
    assert len(free) == len(gpio) == 34
    mapping.update({str(p): pin for p, pin in zip(free, gpio)})
    return mapping
