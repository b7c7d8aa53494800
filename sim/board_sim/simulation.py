"""The board design on Verilator with the MuJoCo plant on its pins, one control period per step.

:class:`BoardSimulation` runs :class:`hdl.board.BoardTop` (the design ``make bitstream`` wraps in
the DE0-Nano's I/O buffers) in the native harness of :mod:`sim.rtl.board_harness`: the ADC's SPI
pins are fed by the plant (the single voice coil for one channel, the manipulator for three),
the PWM outputs are averaged over each control period into the coil voltages.
:class:`BoardLink` is the host tool's link straight into it, in this process.

Time mapping: control period k of the board (between the chip-select edges that start
conversions k and k + 1) is plant tick k. Conversion k delivers the plant's reading after k
ticks (conversion 0 the plant at rest); the plant holds, over tick k, the mean voltage the
bridge put on the coil in that window. With ``record=True`` the simulation keeps what the core
read per conversion, the coil voltages and the true positions, so a run can be replayed through
the :class:`gen.model.IntModel` (:mod:`sim.board_sim.replay`); the ``sensor_hook`` and
``coil_hook`` inject faults.
"""

import math

import numpy as np

from boards.host import Link
from hdl.board import BoardTop
from sim.plant import Plant
from sim.rtl import VerilatorBoard, build_board_harness

__all__ = ["BoardSimulation", "BoardLink"]


class BoardSimulation:
    """The board harness with the plant on its pins, one control period per :meth:`step`.

    Parameters
    ----------
    cfg : AdrcConfig
    board : BoardConfig
        The board around the core (:class:`gen.board.BoardConfig`).
    plant_cfg : PlantConfig
        It must agree with ``cfg`` (:meth:`PlantConfig.check_controller`; make it with
        :meth:`PlantConfig.for_controller`).
    build_root : path
        Harness build cache.
    trace : bool
        Use the FST-capable build (:meth:`trace`).
    record : bool
        Keep per-conversion records (:meth:`records`).
    core : CoreOptions or None
        How the core is built (:class:`gen.design_file.CoreOptions`; default the defaults).
    netlist, netlist_flags
        A gate-level netlist of the board to run in place of its RTL, and its Verilator
        options (:func:`sim.rtl.board_harness.build_board_harness`; :mod:`sim.gls`).
    gated : bool or None
        The clock-gated, counter-skipping build (``None``: unless ``trace`` or a netlist;
        ``False``: every block clocked on every cycle, a reference for the fast build:
        :func:`sim.rtl.board_harness.build_board_harness`).

    Members
    -------
    board : BoardTop
    hw : VerilatorBoard
    plant : Plant
    periods : int
        Control periods completed since reset.
    sensor_hook : callable or None
        ``hook(period, counts) -> counts``: what the ADC converts instead of the plant's
        reading (fault injection: stuck-at, dropout to a rail, bursts); ``None``: the plant.
    coil_hook : callable or None
        ``hook(period, volts) -> volts``: what the plant gets instead of the bridge's mean
        voltages (an open coil, a supply sag); ``None``: the bridge's.
    """

    def __init__(self, cfg, board, plant_cfg, build_root, *, trace=False, record=False,
                 log=print, core=None, netlist=(), netlist_flags=(), gated=None):
        plant_cfg.check_controller(cfg)
        if plant_cfg.n_channels != cfg.channels:
            raise ValueError(f"the plant model {plant_cfg.model!r} has {plant_cfg.n_channels} "
                             f"channels; cfg.channels is {cfg.channels}")
        self.cfg = cfg
        self.board = BoardTop(cfg, board, core)
        lib = build_board_harness(self.board, build_root, trace=trace, log=log,
                                  netlist=netlist, netlist_flags=netlist_flags, gated=gated)
        self.hw = VerilatorBoard(lib, self.board)
        self.plant = Plant(plant_cfg)
        self.periods = 0
        self.sensor_hook = None
        self.coil_hook = None
        self._record = record
        self._words, self._volts, self._true = [], [], []
        self._bridge, self._leds, self._current = [], [], []
        # The window from reset to conversion 0; conversion 0 reads the plant at rest.
        self.hw.run_period()
        self._convert(self.plant.reset())

    def _convert(self, counts):
        counts = [int(c) for c in counts]
        if self.sensor_hook is not None:
            counts = [int(c) for c in self.sensor_hook(self.periods, counts)]
        self.hw.set_adc(counts)
        if self._record:
            self._words.append(self.hw.adc_words(counts))
            self._true.append(self.plant.true_counts.tolist())

    def step(self):
        """One control period: clock the board to the next conversion, step the plant with the
        window's mean coil voltages, set the ADC to the new reading. Returns the bytes the
        board sent meanwhile."""
        cycles, on_a, on_b = self.hw.run_period()
        supply = self.cfg.supply_volts
        bridge = [supply * (a - b) / cycles for a, b in zip(on_a, on_b)]
        volts = bridge if self.coil_hook is None else list(self.coil_hook(self.periods, bridge))
        if self._record:
            self._bridge.append(bridge)
            self._volts.append(volts)
            self._leds.append(self.hw.leds)
        self._convert(self.plant.step(volts))
        if self._record:
            self._current.append(self.plant.coil_current_a.tolist())
        self.periods += 1
        return self.hw.receive()

    def send(self, data):
        """Bytes onto the board's ``uart_rx`` line (queued, sent at the bit time)."""
        self.hw.send(data)

    @property
    def board_time_s(self):
        return self.periods * self.cfg.period_s

    def first_core_conversion(self):
        """Index (into :meth:`records`' ``adc_words``) of the conversion the core's first tick
        reads.

        The board holds the core in reset until a conversion of every channel is inside the
        watchdog's range, and releases it so that its first tick falls right after the next
        conversion (:mod:`hdl.board`): that conversion is the core's first sensor sample.
        """
        wd = self.board.watchdog
        for k, row in enumerate(self._words):
            if all(wd.min_counts <= w <= wd.max_counts for w in row):
                return k + 1
        raise ValueError("no conversion has had every channel in range: the core has not "
                         "started")

    def records(self):
        """``{"adc_words": (conversions, channels), "volts": (periods, channels),
        "bridge_volts": (periods, channels), "leds": (periods,), "coil_current_a": (periods,
        channels), "true_counts": (conversions, channels)}`` as arrays (``record=True``).

        Window ``k`` (``volts[k]``, ``leds[k]`` at its end) follows conversion ``k``;
        ``bridge_volts`` is the bridge's mean voltage, ``volts`` what the plant got (they differ
        only under a ``coil_hook``)."""
        return {"adc_words": np.array(self._words, dtype=np.int64),
                "volts": np.array(self._volts, dtype=float),
                "bridge_volts": np.array(self._bridge, dtype=float),
                "leds": np.array(self._leds, dtype=np.int64),
                "coil_current_a": np.array(self._current, dtype=float),
                "true_counts": np.array(self._true, dtype=float)}

    def close(self):
        self.hw.close()


class BoardLink(Link):
    """The host tool's :class:`~boards.host.tool.Link` straight into a :class:`BoardSimulation`
    in this process: timeouts and sleeps are board time (the simulation is stepped through
    them), so no slack is needed. For tests and scripted runs (fault injection) that drive the
    board from Python without a serial port."""

    def __init__(self, sim):
        self.sim = sim
        self._pending = bytearray()

    def write(self, data):
        self.sim.send(data)

    def read(self, timeout_s):
        periods = max(1, math.ceil(timeout_s / self.sim.cfg.period_s))
        for _ in range(periods):
            if self._pending:
                break
            self._pending += self.sim.step()
        data, self._pending = bytes(self._pending), bytearray()
        return data

    def sleep(self, seconds):
        for _ in range(math.ceil(seconds / self.sim.cfg.period_s)):
            self._pending += self.sim.step()
