"""The board's I/O blocks: the host link (:mod:`~hdl.io.link` with its frame format
:mod:`~hdl.io.link_format`, the dispatcher :mod:`~hdl.io.dispatch`), the logger, the UART, the
SPI ADC reader, the H-bridge PWM and the watchdog, with the formal specifications of the link and
the watchdog beside them (:mod:`~hdl.io.link_formal`, :mod:`~hdl.io.watchdog_formal`).

The door is lazy (:func:`gen.door.attach`): a name's module is imported on first use, so the
host side (:mod:`boards.host.protocol`), which needs only the frame format, does not load the
gateware blocks, and a build does not load the formal specifications. The frame format and the
two formal specifications are public modules, read qualified (``fmt.Command``, ``lf.LinkSpec``).
"""

from gen import door

__getattr__, __dir__, __all__ = door.attach(__name__, submodules=[
    "link_format", "link_formal", "watchdog_formal",
], attrs={
    "dispatch": ["Dispatcher"],
    "link": ["COUNTERS", "FrameParser", "HeaderLayout", "RequestLayout", "ResponseFramer"],
    "link_format": ["CRC_PARAMETERS", "Command", "Fault", "Flag", "Ident", "LINK_FORMAT_VERSION",
                    "MAX_REQUEST_PAYLOAD", "MAX_RESPONSE_PAYLOAD", "REQUEST_LENGTH",
                    "RESPONSE_FLAG", "Result", "STATUS_FIELDS", "STATUS_LENGTH", "SYNC",
                    "TARGET_CHANNELS"],
    "logger": ["LogLayout", "Logger", "log_layout"],
    "pwm": ["HBridgePwm"],
    "spi_adc": ["Adc128s022", "SpiAdc16Reader"],
    "uart": ["UARTRx", "UARTTx", "baud_divider"],
    "watchdog": ["Watchdog"],
})
