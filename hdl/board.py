"""The board design: ADRC core + sensor ADC + H-bridge PWM + UART host link + logger + watchdog.

:class:`BoardTop` is the whole design with plain pins as ports (what a simulator drives);
:class:`boards.top.De0NanoTop` puts it on the DE0-Nano's resources (:mod:`boards.de0_nano`)
for ``platform.build``. The simulation test runs :class:`BoardTop` itself: the platform's top adds
Intel I/O buffers that no open simulator models.

Timing of a control period (``T`` clock cycles, 2,400 at 50 MHz and 48 us)::

    phase 0        sensor conversion starts; watchdog stale check of the previous period
    phase ~S       sample(s) registered (S = conversion time, see ``conversion_cycles``)
    phase S+2      the board strobes the core's ``tick``: it latches the sensors and computes
                   for ``latency`` cycles
    +latency       ``done``: u, observer states out; logger writes one entry; PWM codes latched
    +4             a new PWM period starts with the new code (the PWM period is ``T`` by default)

So a sample is at most ``S + 2`` cycles old when the core uses it, and u acts on the coil
``latency + 4`` cycles after the sample, for exactly one period. The core is held in reset until
the first in-range sample is registered, so that it initialises its observer and reference on a
real position (it starts from the sensor reading of its first tick); the board strobes its
``tick`` once per period right after the conversion (the core has no timer of its own). The PWM
is held in reset until 4 cycles after the core's first ``done``, which aligns its periods with
the core's updates.

Faults: while the watchdog has a fault latched the PWM codes are 0 (0 V) and the core is held
in reset again; after the host's CLEAR_FAULTS it restarts exactly as at power-up, from the first
good sample (its first tick after the release initialises the observer and reference on that
sample), so the bridge goes from the 0 V of the fault to the controller's voltage without a
step from stale states. Run-time gains survive that reset (:meth:`BoardTop._gain_shadow`).

PWM code: u (volts * 2**u_frac_bits, saturated at ``u_limit_raw`` = supply) is scaled to the PWM
full scale (code ``2**15 - 1`` = supply volts) with one constant multiply and round-half-up
(:func:`gen.board.pwm_code`); with several channels one scaler serves them all on the engine's
write-back stream.

The board reads the core's outputs where it needs them: u (PWM, logger) from the core's
register, the logged z2/z3 requantised as the engine writes them back, and for the watchdog only
whether |z3| passed its limit (:meth:`BoardTop._write_back`); the core's other output registers
are read by nothing on the board and synthesis drops them (simulations still show them).
"""


from amaranth import Array, Cat, Module, Mux, Signal, signed
from amaranth.hdl import ResetInserter
from amaranth.lib import wiring
from amaranth.lib.wiring import In, Out

from gen.board import (
    LOG_VARIABLES,
    PWM_CODE_WIDTH,
    SCALE_SHIFT,
    SENSORS,
    BoardConfig,
    pwm_code,
    pwm_scale,
)
from gen.checks import check_int, check_real
from gen.config import AdrcConfig
from gen.design import derive
from gen.design_file import CoreOptions, design_hash, pipeline_named
from gen.schedule import latency_cycles_for
from hdl._validating import validating
from hdl.core import GAIN_NAMES, OUTPUT_KEYS, AdrcCore
from hdl.fixedpoint import requant, rescale, shape_of
from hdl.io import (
    COUNTERS,
    Adc128s022,
    Dispatcher,
    FrameParser,
    HBridgePwm,
    Logger,
    ResponseFramer,
    SpiAdc16Reader,
    UARTRx,
    UARTTx,
    Watchdog,
    baud_divider,
    log_layout,
)
from hdl.io import link_format as fmt

__all__ = ["BoardTop", "BoardConfig", "CoreOptions", "SENSORS", "PWM_CODE_WIDTH", "LED_BITS",
           "pwm_code", "pwm_scale", "default_disturbance_limit_volts", "board_ident"]

#: Meaning of the eight LEDs, LED0 first.
#: ``fault``: any fault latched (the bridge at 0 V); ``fault_disturbance``: one of them is the
#: disturbance limit (the host's READ_STATUS tells which).
LED_BITS = ("heartbeat", "moving", "logging", "log_full", "fault", "fault_disturbance",
            "link_activity", "link_error")


def default_disturbance_limit_volts(cfg):
    """The watchdog's default disturbance limit, volts: halfway between the largest disturbance
    the design lets a planned maneuver meet and the one a dead loop converges to.

    The observer's z3 estimates the total disturbance f of ``y'' = f + b u``; ``-f / b`` is the
    voltage that cancels it. On the plant the controller is designed for, f is friction,
    back-EMF and gravity, and the tf table (:mod:`gen.tables`) makes every maneuver need at
    most ``tf_supply_fraction * supply`` in all (inertia included), so ``|z3| / b`` stays below
    it. When the coil stops acting on the sensed position (an open coil, a stuck sensor, a
    jammed slider) the observer attributes the whole missing response to f: z3 tends to
    ``-b u``, and with the controller's u at the limit to ``b * supply``. The limit is the
    midpoint, ``(1 + tf_supply_fraction) / 2 * supply`` (18 V at +-24 V and 1/2). Measured on
    the board simulation (``make faults``): healthy maneuvers up to 4 V, 12.9 V with the Table
    V rig's doubled mass on a 5.5 mm move; a stuck sensor or an open coil reach 24 V.
    """
    return (1 + cfg.tf_supply_fraction) / 2 * cfg.supply_volts


def conversion_cycles(sensor, sclk_div, frames):
    """Upper bound of the cycles from a conversion start to the last sample's strobe.

    A :class:`~hdl.io.spi_adc.SpiFrame` takes ``34 * sclk_div + 2`` cycles (CS setup, 16 SCLK
    periods, CS hold, the start and done cycles); consecutive frames of a scan add one cycle.
    """
    return frames * (34 * sclk_div + 3) + 2


def board_ident(cfg, board=None, core=None, *, design=None):
    """The :class:`~hdl.io.link_format.Ident` a board of this design answers IDENT with (what
    :class:`BoardTop` is built with: a host compares it with the board's without building).

    Parameters
    ----------
    cfg : AdrcConfig
    board : BoardConfig or None
        Default ``BoardConfig()``; resolved for ``cfg``.
    core : CoreOptions or None
        Default ``CoreOptions()``.
    design : gen.design.Design or None
        ``derive(cfg)`` by default.
    """
    board = (BoardConfig() if board is None else board).resolved(cfg)
    core = CoreOptions() if core is None else core
    design = derive(cfg) if design is None else design
    layout = log_layout(design, variables=board.log_variables, bits=board.log_bits,
                        channel=board.log_channel, depth=board.log_depth)
    return fmt.Ident(
        version=fmt.LINK_FORMAT_VERSION, design_hash=design_hash(cfg, core, board),
        channels=cfg.channels, clock_hz=round(cfg.clock_hz), tick_cycles=board.tick_cycles(cfg),
        runtime_gains=core.runtime_gains, log_channel=layout.channel, log_depth=layout.depth,
        log_fields=tuple((f.name, f.stored) for f in layout.fields),
        formats=tuple((v, getattr(design.fmt, v)) for v in LOG_VARIABLES))


class BoardTop(wiring.Component):
    """The complete board design with plain pins.

    Parameters
    ----------
    cfg : AdrcConfig
        The core's configuration; ``cfg.channels`` bridges (1 to 3, the DE0-Nano has three
        H-bridge resources). The paper's experiment rig is one channel.
    board : BoardConfig or None
        Everything around the core (sensor, SPI, UART, PWM, logger, watchdog, link timeout:
        :class:`gen.board.BoardConfig`); default ``BoardConfig()``, resolved for ``cfg``.
    core : CoreOptions or None
        How the core is built (:class:`gen.design_file.CoreOptions`: pipeline, read ports,
        microcode, run-time gains); default ``CoreOptions()``. With run-time gains, LOAD_GAINS
        loads a gain (index into ``hdl.core.GAIN_NAMES``, raw value in that coefficient's
        format, see the manifest).

    Members
    -------
    uart_rx : In(1); uart_tx : Out(1)
    adc_sclk, adc_cs, adc_copi : Out(1); adc_cipo : In(1)
        SPI pins; ``adc_cs`` is active high (the platform inverts it to CS_N).
    pwm_a, pwm_b, pwm_en : Out(channels)
        H-bridge gates (see :class:`~hdl.io.pwm.HBridgePwm`).
    leds : Out(8)
        :data:`LED_BITS`.
    """

    def __init__(self, cfg, board=None, core=None):
        built = []   # the sub-components, silenced with the board if a later check fails
        with validating(self, built):
            if not isinstance(cfg, AdrcConfig):
                raise TypeError(f"cfg must be an AdrcConfig, not {cfg!r}")
            board = BoardConfig() if board is None else board
            core = CoreOptions() if core is None else core
            if not isinstance(board, BoardConfig):
                raise TypeError(f"board must be a BoardConfig, not {board!r}")
            if not isinstance(core, CoreOptions):
                raise TypeError(f"core must be a CoreOptions, not {core!r}")
            check_int("channels", cfg.channels, 1, fmt.TARGET_CHANNELS)
            if cfg.sensor_bits != 16:
                raise ValueError(f"cfg.sensor_bits must be 16 (the ADC interfaces deliver 16-bit "
                                 f"counts), not {cfg.sensor_bits}")
            board = board.resolved(cfg)
            design = derive(cfg)
            tick = board.tick_cycles(cfg)
            latency = latency_cycles_for(cfg, core.read_ports, pipeline_named(core.pipeline))
            frames = 1 if board.sensor == "ext_adc" else len(board.adc_channels) + 1
            conv = conversion_cycles(board.sensor, board.sclk_div, frames)
            if conv + latency + 10 > tick:
                raise ValueError(f"tick_divider = {tick} is too short: a conversion takes up to "
                                 f"{conv} cycles and the core {latency}; allowed "
                                 f"tick_divider >= {conv + latency + 10}")
            pwm_freq_hz = (cfg.clock_hz / tick if board.pwm_freq_hz is None
                           else board.pwm_freq_hz)
            check_real("pwm_freq_hz", pwm_freq_hz, 20e3)
            baud_divider(cfg.clock_hz, board.baud)
            layout = log_layout(design, variables=board.log_variables, bits=board.log_bits,
                                channel=board.log_channel, depth=board.log_depth)
            ident = board_ident(cfg, board, core, design=design)
            # Sub-components last: each one built before a later one rejects its parameters
            # is silenced with the board, so a rejected BoardTop leaves no "never elaborated"
            # warnings.
            limit_volts = (default_disturbance_limit_volts(cfg)
                           if board.disturbance_limit_volts is None
                           else board.disturbance_limit_volts)
            check_real("disturbance_limit_volts", limit_volts, 0.0, cfg.supply_volts)
            z3_fmt = design.fmt.z3
            limit_raw = round(limit_volts * design.coefs.bt2.value * 2 ** z3_fmt.frac_bits)
            built.append(AdrcCore(cfg, design=design, **core.core_args()))
            built.append(Watchdog(channels=cfg.channels, sample_bits=16,
                                  min_counts=board.valid_min_counts,
                                  max_counts=board.valid_max_counts,
                                  max_missed_ticks=board.max_missed_ticks,
                                  disturbance_bits=z3_fmt.width if limit_raw else 0,
                                  disturbance_limit=max(1, limit_raw)))
            built.append(HBridgePwm(channels=cfg.channels, code_width=PWM_CODE_WIDTH,
                                    clk_freq_hz=cfg.clock_hz, pwm_freq_hz=pwm_freq_hz,
                                    dead_cycles=board.dead_cycles))
            core_block, watchdog, pwm = built
        self._cfg = cfg
        self._board = board
        self._core_options = core
        self._design = design
        self._tick = tick
        self._conversion_cycles = conv
        self._layout = layout
        self._ident = ident
        self._core = core_block
        self._watchdog = watchdog
        self._pwm = pwm
        n = cfg.channels
        super().__init__({
            "uart_rx": In(1, init=1), "uart_tx": Out(1),
            "adc_sclk": Out(1), "adc_cs": Out(1), "adc_copi": Out(1), "adc_cipo": In(1),
            "pwm_a": Out(n), "pwm_b": Out(n), "pwm_en": Out(n),
            "leds": Out(8),
        })

    cfg = property(lambda self: self._cfg)
    board = property(lambda self: self._board)
    core_options = property(lambda self: self._core_options)
    design = property(lambda self: self._design)
    layout = property(lambda self: self._layout)
    ident = property(lambda self: self._ident)
    sensor = property(lambda self: self._board.sensor)
    adc_channels = property(lambda self: self._board.adc_channels)
    tick_divider = property(lambda self: self._tick)
    conversion_cycles = property(lambda self: self._conversion_cycles)
    pwm = property(lambda self: self._pwm)
    watchdog = property(lambda self: self._watchdog)
    latency_cycles = property(lambda self: self._core.latency_cycles)

    def silence_unused(self):
        """Declare this design read for its parameters only (a simulation whose build is
        cached): no "created but never used" warnings from it and its blocks."""
        for component in (self, self._core, self._watchdog, self._pwm):
            component._MustUse__silence = True

    @property
    def uart_divider(self):
        return baud_divider(self._cfg.clock_hz, self._board.baud)

    def describe(self):
        """Parameters a host or a test needs (JSON-able)."""
        return {"channels": self._cfg.channels, "sensor": self.sensor,
                "tick_divider": self._tick, "conversion_cycles": self._conversion_cycles,
                "core_latency_cycles": self._core.latency_cycles,
                "pwm_period_cycles": self._pwm.period, "pwm_full_scale": self._pwm.full_scale,
                "dead_cycles": self._pwm.dead_cycles, "uart_divider": self.uart_divider,
                "supply_volts": self._cfg.supply_volts, "log": self._layout.describe(),
                "u_limit_raw": self._design.u_limit_raw, "u_frac_bits": self._cfg.u_frac_bits,
                "design_hash": self._ident.design_hash,
                "link_format_version": self._ident.version}

    def _gain_shadow(self, m, core, disp, hold):
        """Run-time gains that survive the core's reset by a fault.

        Every LOAD_GAINS goes to the core at once (it applies at the next tick, as the core's
        port promises) and to a shadow register here. The reset that restarts the observer
        after a fault also resets the core's gain registers to the built-in values, so in the
        cycles after the release (the first tick is a period later) the board writes every
        shadow value back through the same port, one per cycle; a host write in such a cycle
        goes first and the replay waits a cycle.
        """
        bits = self._cfg.coef_bits
        shadow = [Signal(bits, name=f"gain_shadow_{g}", init=getattr(self._design.coefs, g).raw)
                  for g in GAIN_NAMES]
        with m.If(disp.gain_write):
            with m.Switch(disp.gain_index):
                for idx in range(len(GAIN_NAMES)):
                    with m.Case(idx):
                        m.d.sync += shadow[idx].eq(disp.gain_value)
        replay = Signal(range(len(GAIN_NAMES) + 1), init=len(GAIN_NAMES))
        with m.If(hold):
            m.d.sync += replay.eq(0)
        with m.Elif((replay != len(GAIN_NAMES)) & ~disp.gain_write):
            m.d.sync += replay.eq(replay + 1)
        replaying = ~hold & (replay != len(GAIN_NAMES)) & ~disp.gain_write
        with m.If(replaying):
            m.d.comb += [core.gain_write.eq(1), core.gain_index.eq(replay),
                         core.gain_value.eq(Array(shadow)[replay])]
        with m.Else():
            m.d.comb += [core.gain_write.eq(disp.gain_write),
                         core.gain_index.eq(disp.gain_index),
                         core.gain_value.eq(disp.gain_value)]

    def _write_back(self, m, key, channel):
        """The core engine's write-back of output ``key`` of ``channel``: the strobe of the
        cycle it is written (once per tick, before ``done``) and its value in the output's
        format (:class:`hdl.core.AdrcEngine`'s stream; :class:`~hdl.core.AdrcCore`'s
        registers latch the same)."""
        e = self._core.engine
        value = Signal(shape_of(getattr(self._design.fmt, key)), name=f"wb_{key}_{channel}")
        m.d.comb += value.eq(e.out_data)
        return (e.out_valid & (e.out_key == OUTPUT_KEYS.index(key))
                & (e.out_channel == channel)), value

    def elaborate(self, platform):
        m = Module()
        phase, period_start = self._period(m)
        sensors, sample_valid, raw = self._sensor_inputs(m, period_start)
        m.submodules.watchdog = wd = self._watchdog
        self._watchdog_inputs(m, wd, raw, sample_valid, period_start)
        hold, core_tick = self._core_control(m, wd, phase, sample_valid, sensors)
        parser, disp = self._link(m, hold)
        logger = self._logger(m, sensors, disp)
        self._status(m, wd, parser, disp, logger, sensors)
        self._pwm_output(m, wd)
        self._leds(m, wd, parser, logger, core_tick)
        return m

    def _period(self, m):
        """The control-period phase counter; ``period_start`` at phase 0."""
        T = self._tick
        phase = Signal(range(T))
        period_start = Signal()
        m.d.comb += period_start.eq(phase == 0)
        m.d.sync += phase.eq(Mux(phase == T - 1, 0, phase + 1))
        return phase, period_start

    def _sensor_inputs(self, m, period_start):
        """The ADC interface: a conversion per period; the registered samples, their
        per-channel valid strobes and the raw sample stream (for the watchdog)."""
        n, board = self._cfg.channels, self._board
        sensors = [Signal(16, name=f"sensor_{i}") for i in range(n)]
        sample_valid = Signal(n)
        if board.sensor == "ext_adc":
            m.submodules.adc = adc = SpiAdc16Reader(sclk_div=board.sclk_div)
            m.d.comb += [adc.start.eq(period_start), self.adc_sclk.eq(adc.sclk),
                         self.adc_cs.eq(adc.cs), self.adc_copi.eq(0), adc.cipo.eq(self.adc_cipo),
                         sample_valid[0].eq(adc.sample.valid)]
            with m.If(adc.sample.valid):
                m.d.sync += sensors[0].eq(adc.sample.payload)
            return sensors, sample_valid, adc.sample.payload
        m.submodules.adc = adc = Adc128s022(channels=board.adc_channels,
                                            sclk_div=board.sclk_div)
        m.d.comb += [adc.start.eq(period_start), self.adc_sclk.eq(adc.sclk),
                     self.adc_cs.eq(adc.cs), self.adc_copi.eq(adc.copi),
                     adc.cipo.eq(self.adc_cipo)]
        for i, ch in enumerate(board.adc_channels):
            hit = adc.samples.valid & (adc.samples.payload.channel == ch)
            m.d.comb += sample_valid[i].eq(hit)
            with m.If(hit):
                m.d.sync += sensors[i].eq(adc.samples.payload.counts)
        return sensors, sample_valid, adc.samples.payload.counts

    def _watchdog_inputs(self, m, wd, raw, sample_valid, period_start):
        """The watchdog's samples, period strobe and disturbance verdicts."""
        n, core = self._cfg.channels, self._core
        for i in range(n):
            m.d.comb += wd.samples[i].eq(raw)   # looked at only with its sample_valid bit
        m.d.comb += [wd.sample_valid.eq(sample_valid), wd.tick.eq(period_start)]
        if not wd.disturbance_bits:
            return
        # Checked when the core's outputs are valid (done); the core holds no tick in reset.
        # The board decides |z3| > limit when the engine writes z3 back (it stays until
        # done) and hands the watchdog a value with that verdict, the limit + 1 or 0: one
        # register bit per channel instead of a copy of z3, the watchdog (and its proof)
        # unchanged.
        m.d.comb += wd.disturbance_valid.eq(core.done)
        limit = wd.disturbance_limit
        for i in range(n):
            written, z3 = self._write_back(m, "z3", i)
            over = Signal(name=f"z3_over_limit_{i}", reset_less=True)
            with m.If(written):
                m.d.sync += over.eq((z3 > limit) | (z3 < -limit))
            m.d.comb += wd.disturbance[i].eq(Mux(over, limit + 1, 0))

    def _core_control(self, m, wd, phase, sample_valid, sensors):
        """The core, held until the first good sample and while a fault is latched, and its
        tick strobe; returns ``(hold, core_tick)``."""
        n, core = self._cfg.channels, self._core
        hold = Signal(init=1)
        have_sample = Signal()
        # The ADC128S022 delivers the channels of a scan in consecutive frames, one sample_valid
        # bit at a time: remember which channels have delivered.
        seen = Signal(n)
        # Released at phase conv + 3: its first tick is T - 1 cycles later, at phase conv + 2.
        tick_phase = self._conversion_cycles + 2
        release_phase = tick_phase + 1
        with m.If(wd.safe):
            # A latched fault holds the core in reset: its observer, reference and profile
            # restart from the first good sample after the host's clear, through the same
            # initialisation as at power-up (z1 = p = y, z2 = z3 = v = 0, so u starts at 0 V,
            # the voltage the bridge held while faulted), instead of resuming from states that
            # integrated the bad samples.
            m.d.sync += [hold.eq(1), have_sample.eq(0), seen.eq(0)]
        with m.Else():
            m.d.sync += seen.eq(seen | sample_valid)
            with m.If(sample_valid.any() & (seen | sample_valid).all()):
                m.d.sync += have_sample.eq(1)
            with m.If(hold & have_sample & (phase == release_phase - 1)):
                m.d.sync += hold.eq(0)
        core_tick = Signal()
        m.d.comb += core_tick.eq(~hold & (phase == tick_phase))
        m.submodules.core = ResetInserter(hold)(core)
        m.d.comb += core.tick.eq(core_tick)
        for i in range(n):
            m.d.comb += getattr(core, f"sensor_{i}").eq(sensors[i])
        return hold, core_tick

    def _link(self, m, hold):
        """UART, frame parser, dispatcher and response framer; the dispatcher drives the
        core's start, targets and (with run-time gains) its gain port."""
        cfg, core, n = self._cfg, self._core, self._cfg.channels
        div = self.uart_divider
        m.submodules.uart_rx = urx = UARTRx(clk_freq_hz=cfg.clock_hz, baud=self._board.baud)
        m.submodules.uart_tx = utx = UARTTx(clk_freq_hz=cfg.clock_hz, baud=self._board.baud)
        m.submodules.parser = parser = FrameParser(
            timeout_cycles=min(2 ** 24, self._board.link_timeout_bits * div))
        m.submodules.framer = framer = ResponseFramer()
        gains = core.runtime_gains
        m.submodules.dispatch = disp = Dispatcher(
            channels=n, layout=self._layout, gain_count=len(GAIN_NAMES) if gains else 0,
            gain_bits=cfg.coef_bits, ident=self._ident.encode())
        if gains:
            self._gain_shadow(m, core, disp, hold)
        m.d.comb += [urx.rx.eq(self.uart_rx), self.uart_tx.eq(utx.tx)]
        wiring.connect(m, urx.data, parser.rx)
        wiring.connect(m, parser.request, disp.request)
        wiring.connect(m, disp.header, framer.header)
        wiring.connect(m, disp.payload, framer.payload)
        wiring.connect(m, framer.tx, utx.data)
        m.d.comb += core.start.eq(disp.start)
        for i in range(n):
            m.d.comb += getattr(core, f"target_{i}").eq(disp.targets[i])
        return parser, disp

    def _logger(self, m, sensors, disp):
        """The logger, fed one entry per ``done`` and read by the dispatcher."""
        core, lay = self._core, self._layout
        ch = lay.channel
        # The logger takes its fields requantised to the stored formats. y is the sample the
        # core latched at its tick: the sensor register still holds it at done, because the
        # next conversion starts only at the next period (phase 0) and done comes before it
        # (tick_divider >= conversion + latency + 10 is checked above). u is the core's u
        # register, which the PWM reads too. The other outputs are requantised as the engine
        # writes them back and held in registers of the stored width (the core's own output
        # registers of them are then read by nothing, and synthesis drops them).
        m.submodules.logger = logger = Logger(lay, requantise=False)
        for f in lay.fields:
            if f.name in ("y", "u"):
                # in the field's source format first, as the core's own port has it
                src = Signal(shape_of(f.source), name=f"log_{f.name}_source")
                m.d.comb += [
                    src.eq(sensors[ch] if f.name == "y" else getattr(core, f"u_{ch}")),
                    logger.values[f.name].eq(requant(src, f.source.frac_bits, f.stored))]
                continue
            written, value = self._write_back(m, f.name, ch)
            held = Signal(shape_of(f.stored), name=f"log_{f.name}", reset_less=True)
            with m.If(written):
                m.d.sync += held.eq(requant(value, f.source.frac_bits, f.stored))
            m.d.comb += logger.values[f.name].eq(held)
        m.d.comb += [logger.strobe.eq(core.done), logger.arm.eq(disp.start),
                     logger.read_addr.eq(disp.log_addr), logger.read_en.eq(disp.log_read),
                     disp.log_data.eq(logger.read_data)]
        return logger

    def _status(self, m, wd, parser, disp, logger, sensors):
        """The READ_STATUS sources and the host's fault clear."""
        core = self._core
        m.d.comb += [
            disp.safe.eq(wd.safe), wd.clear.eq(disp.clear_faults),
            disp.faults.eq(wd.faults),
            disp.flags.eq(Cat(core.moving, logger.recording, logger.full)),
            disp.log_count.eq(logger.count),
            disp.sensor_0.eq(sensors[0]),
        ]
        for name in COUNTERS:
            m.d.comb += getattr(disp, name).eq(getattr(parser, name))

    def _pwm_output(self, m, wd):
        """u -> PWM codes (0 while a fault is latched), the PWM aligned with ``done``."""
        core, d, n = self._core, self._design, self._cfg.channels
        pwm = self._pwm
        pwm_hold = Signal(init=1)
        align = Signal(range(5))
        with m.If(pwm_hold & (core.done | (align != 0))):
            m.d.sync += align.eq(align + 1)
            with m.If(align == 3):
                m.d.sync += pwm_hold.eq(0)
        m.submodules.pwm = ResetInserter(pwm_hold)(pwm)
        scale = pwm_scale(d.u_limit_raw)
        if n == 1:
            codes = [rescale(core.u_0 * scale, SCALE_SHIFT, 0)]
        else:
            # One scaler for every channel, on the engine's write-back stream (the u of each
            # channel comes in a cycle of its own): each channel holds its 16-bit code, latched
            # with u, instead of a scaler of its own (a multiplier and a wide rounding adder).
            u_written = Signal(shape_of(d.fmt.u))
            m.d.comb += u_written.eq(core.engine.out_data)
            scaled = rescale(u_written * scale, SCALE_SHIFT, 0)
            codes = []
            for i in range(n):
                written, _ = self._write_back(m, "u", i)
                code = Signal(signed(PWM_CODE_WIDTH), name=f"pwm_code_{i}", reset_less=True)
                with m.If(written):
                    m.d.sync += code.eq(scaled)
                codes.append(code)
        for i in range(n):
            m.d.comb += pwm.code[i].eq(Mux(wd.safe, 0, codes[i]))
        m.d.comb += [pwm.strobe.eq(core.done | wd.safe), pwm.enable.eq(1),
                     self.pwm_a.eq(pwm.a), self.pwm_b.eq(pwm.b), self.pwm_en.eq(pwm.en)]

    def _leds(self, m, wd, parser, logger, core_tick):
        """:data:`LED_BITS`."""
        core = self._core
        ticks = Signal(14)
        with m.If(core_tick):
            m.d.sync += ticks.eq(ticks + 1)
        activity = Signal()
        with m.If(parser.request.valid & parser.request.ready):
            m.d.sync += activity.eq(~activity)
        # "any error counter above 0", without comparing 96 counter bits: the counters only
        # count up (saturating, cleared by reset alone), and a counter's first step sets its
        # bit 0, so a sticky OR of the bits 0 is high from the same cycle on.
        first_bits = Cat(*(getattr(parser, c)[0] for c in COUNTERS if c != "frames_ok")).any()
        errors_seen = Signal()
        with m.If(first_bits):
            m.d.sync += errors_seen.eq(1)
        errors = errors_seen | first_bits
        m.d.comb += self.leds.eq(Cat(
            ticks[-1], core.moving, logger.recording, logger.full,
            wd.safe, (wd.faults & fmt.Fault.DISTURBANCE) != 0, activity, errors))
