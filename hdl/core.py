"""The ADRC core: all channels on one shared multiplier, sequenced once per control tick.

Architecture
------------
A control tick is 2,400 clock cycles at 50 MHz and the whole computation needs about a hundred
multiply-adds, so one multiplier serves every operation of every channel (the paper's point is
area on a small FPGA). The channel state lives in *rotating* register arrays: the sequencer always
works on element 0 and rotates every array by one at the end of a channel's pass, so no
channel-indexed multiplexers are needed and, after ``channels`` rotations, each array is back in
order.

One tick, in a fixed number of cycles (the latency does not depend on the data):

1. ``sample``: latch all sensor inputs (and, on a pending start, the latched targets).
2. Pass 1, per channel: observer update, and on a start the displacement d = target - start and
   the running max |d|.
3. Global: tf table lookup for the largest |d|; end-of-profile test; cycloid LUT read.
4. Pass 2, per channel: k = d/tf (on a start), reference velocity and position, the two fal()
   lookups and the n-PD, the control law u = (u0 - z3)/b with saturation.
5. ``present``: all outputs update in the same cycle, with a one-cycle ``valid`` strobe.

Every operation is one of :mod:`hdl.fixedpoint`'s on the formats of :mod:`gen.design`, in the
same order as :class:`gen.model.IntModel`, which is the bit-exact contract for this RTL.

The shared multiplier has an unsigned coefficient port (``coef_bits``) and a signed data port
(``data_bits``). An operation is *issued* in one cycle (operands onto the ports; the product is
registered) and *written back* in a later one (round, add, saturate); independent operations
overlap, so a write-back and the next issue share a cycle.
"""

from amaranth.hdl import Array, Const, Module, Mux, Signal, signed, unsigned
from amaranth.lib import wiring
from amaranth.lib.memory import Memory
from amaranth.lib.wiring import In, Out

from gen.checks import check_int
from gen.config import AdrcConfig, ConfigError
from gen.design import Coefs, derive
from gen.tables import tf_segment_shift
from hdl._validating import validating

from .fixedpoint import clamp, requant, rescale, saturate, shape_of

__all__ = ["AdrcCore", "core_signature", "GAIN_NAMES"]

#: The coefficients a run-time gain port can overwrite, by index (raw values, each in its
#: format ``getattr(design.coefs, name).fmt``, which stays fixed): the fields of
#: :class:`gen.design.Coefs`, in their order.
GAIN_NAMES = Coefs.names()


def core_signature(cfg, design, runtime_gains=False):
    """Port list of the core (also written to the JSON manifest)."""
    f = design.fmt
    members = {"start": In(1)}
    if runtime_gains:
        members["gain_write"] = In(1)
        members["gain_index"] = In(range(len(GAIN_NAMES)))
        members["gain_value"] = In(cfg.coef_bits)
    for i in range(cfg.channels):
        members[f"sensor_{i}"] = In(cfg.sensor_bits)
        members[f"target_{i}"] = In(cfg.sensor_bits)
    for i in range(cfg.channels):
        members[f"u_{i}"] = Out(shape_of(f.u))
        members[f"ref_{i}"] = Out(shape_of(f.ref))
        members[f"z1_{i}"] = Out(shape_of(f.z1))
        members[f"z2_{i}"] = Out(shape_of(f.z2))
        members[f"z3_{i}"] = Out(shape_of(f.z3))
    members["moving"] = Out(1)
    members["valid"] = Out(1)
    members["tick"] = Out(1)
    return wiring.Signature(members)


class AdrcCore(wiring.Component):
    """The multi-channel ADRC core.

    Parameters
    ----------
    cfg : AdrcConfig
    tick_divider : int or None
        Clock cycles per control tick; ``None`` uses ``cfg.tick_cycles`` (2,400 at 50 MHz and
        48 us). A shorter divider only speeds up simulation: the per-tick outputs do not depend
        on it (the datapath is sequenced in a fixed number of cycles after each tick). It must
        leave room for the computation: ``latency + 2 <= tick_divider``.

    Ports
    -----
    sensor_<i> : In(sensor_bits)
        Position samples in ADC counts, latched on the first cycle of each tick.
    target_<i>, start : In
        A one-cycle ``start`` latches all targets; the maneuver begins at the next tick.
    u_<i> : Out(signed)
        Control voltage, format ``design.fmt.u`` (volts * 2**u_frac_bits).
    ref_<i>, z1_<i>, z2_<i>, z3_<i> : Out(signed)
        Reference position (counts) and observer states (formats ``design.fmt``), for
        monitoring and logging.
    moving : Out(1)
        A profile is running.
    valid : Out(1)
        One-cycle strobe: all outputs changed this cycle.
    tick : Out(1)
        One-cycle strobe on the cycle the sensors are latched.
    gain_write, gain_index, gain_value : In (only with ``runtime_gains=True``)
        Overwrite coefficient ``GAIN_NAMES[gain_index]`` with the raw ``gain_value`` (in the
        coefficient's fixed format). A write is held and takes effect at the next tick, so one
        tick never mixes old and new gains. The formats were sized for the configured gains: a
        loaded gain outside them is still saturated, never wrapped, but the worst-case ranges
        no longer hold.

    Members
    -------
    cfg, design, tick_divider, latency_cycles
    """

    def __init__(self, cfg, tick_divider=None, design=None, runtime_gains=False):
        with validating(self):
            if not isinstance(cfg, AdrcConfig):
                raise TypeError(f"cfg must be an AdrcConfig, not {cfg!r}")
            self._cfg = cfg
            self._design = derive(cfg) if design is None else design
            self._build_program()
            if tick_divider is None:
                tick_divider = cfg.tick_cycles
            check_int("tick_divider", tick_divider, self.latency_cycles + 2, 1 << 24,
                      note=f"the computation takes {self.latency_cycles} cycles",
                      error=ConfigError)
        self._tick_divider = tick_divider
        self._runtime_gains = bool(runtime_gains)
        super().__init__(core_signature(cfg, self._design, self._runtime_gains))

    cfg = property(lambda self: self._cfg)
    design = property(lambda self: self._design)
    tick_divider = property(lambda self: self._tick_divider)
    runtime_gains = property(lambda self: self._runtime_gains)

    #: Cycles of each part of the program: pass 1 (observer; the last step rotates the channel
    #: arrays), the global steps (tf lookup, end of profile, LUT read) and pass 2 (profile, n-PD,
    #: law; the last step writes u back and rotates). The passes repeat once per channel.
    PASS1_STEPS, GLOBAL_STEPS, PASS2_STEPS = 9, 3, 17

    @classmethod
    def latency_for(cls, cfg):
        """Tick-to-valid latency in cycles for ``cfg`` (without building a component): the
        sample cycle, the passes, the global steps and the present cycle."""
        return (1 + cfg.channels * cls.PASS1_STEPS + cls.GLOBAL_STEPS
                + cfg.channels * cls.PASS2_STEPS + 1)

    def _build_program(self):
        """The program: one (name, index) per clock cycle of a channel pass or global step."""
        p1 = [(f"p1_{i}", i) for i in range(self.PASS1_STEPS - 1)] + [("p1_rot", None)]
        g = [(f"g_{i}", i) for i in range(self.GLOBAL_STEPS)]
        p2 = [(f"p2_{i}", i) for i in range(self.PASS2_STEPS - 1)] + [("p2_rot", None)]
        self._steps = [("sample", None)] + p1 + g + p2 + [("present", None)]
        self.latency_cycles = self.latency_for(self._cfg)

    def elaborate(self, platform):
        cfg, d = self._cfg, self._design
        f, c = d.fmt, d.coefs
        n = cfg.channels
        F = cfg.state_frac_bits
        PF = cfg.phase_frac_bits
        m = Module()

        # --- tick divider ------------------------------------------------------------------
        div = Signal(range(self._tick_divider), init=self._tick_divider - 1)
        tick = Signal()
        m.d.comb += tick.eq(div == 0)
        m.d.sync += div.eq(Mux(tick, self._tick_divider - 1, div - 1))
        m.d.comb += self.tick.eq(tick)

        # --- tables ------------------------------------------------------------------------
        m.submodules.cycloid_lut = lut = Memory(shape=shape_of(f.gamma),
                                                depth=len(d.cycloid_lut), init=d.cycloid_lut)
        lut_rd = lut.read_port()
        fal_mem = {}
        for w, rom in (("p", d.fal_p), ("v", d.fal_v)):
            sm = Memory(shape=shape_of(rom.slope_fmt), depth=len(rom.slope_raw),
                        init=rom.slope_raw)
            im = Memory(shape=shape_of(rom.icpt_fmt), depth=len(rom.icpt_raw),
                        init=rom.icpt_raw)
            m.submodules[f"fal_{w}_slope"] = sm
            m.submodules[f"fal_{w}_icpt"] = im
            fal_mem[w] = (sm.read_port(), im.read_port(), rom)
        tf_rom = Array(Const(r, cfg.coef_bits) for r in d.inv_tf_raw)

        # --- rotating per-channel state -----------------------------------------------------
        def arr(name, fmt_or_shape):
            shape = shape_of(fmt_or_shape) if hasattr(fmt_or_shape, "frac_bits") else fmt_or_shape
            return [Signal(shape, name=f"{name}_r{i}") for i in range(n)]
        st = {
            "y": arr("y", f.y), "y_prev": arr("y_prev", f.y), "u": arr("u", f.u),
            "z1": arr("z1", f.z1), "z2": arr("z2", f.z2), "z3": arr("z3", f.z3),
            "p": arr("p", f.p), "v": arr("v", f.v), "v_prev": arr("v_prev", f.v),
            "k": arr("k", f.k), "disp": arr("disp", f.d),
            "target": arr("target", unsigned(cfg.sensor_bits)),
            "tgt_new": arr("tgt_new", unsigned(cfg.sensor_bits)),
        }
        tgt_latch = [Signal(cfg.sensor_bits, name=f"tgt_latch_{i}") for i in range(n)]

        def rotate():
            stmts = []
            for a in st.values():
                for i in range(n):
                    stmts.append(a[i].eq(a[(i + 1) % n]))
            return stmts

        y, u, z1, z2, z3 = st["y"][0], st["u"][0], st["z1"][0], st["z2"][0], st["z3"][0]
        p, v, v_prev, k, disp = st["p"][0], st["v"][0], st["v_prev"][0], st["k"][0], st["disp"][0]

        # --- global control state -----------------------------------------------------------
        init_done = Signal()
        init_tick = Signal()       # this tick initialises: no other state is written
        start_req = Signal()
        starting = Signal()        # this tick begins a maneuver
        moving = Signal()
        finishing = Signal()       # this tick ends the profile (phase reached 1)
        phase = Signal(shape_of(f.phase))
        inv_tf = Signal(cfg.coef_bits)
        dmax = Signal(cfg.sensor_bits + 1)
        gamma = Signal(shape_of(f.gamma))

        # Start requests are latched with their targets whenever they come.
        with m.If(self.start):
            m.d.sync += start_req.eq(1)
            for i in range(n):
                m.d.sync += tgt_latch[i].eq(getattr(self, f"target_{i}"))

        # --- shared multiplier ---------------------------------------------------------------
        mul_c = Signal(cfg.coef_bits)
        mul_d = Signal(signed(cfg.data_bits))
        prod = Signal(signed(cfg.coef_bits + cfg.data_bits + 1))
        m.d.sync += prod.eq(mul_c * mul_d)

        def issue(coef_val, data_val):
            return [mul_c.eq(coef_val), mul_d.eq(data_val)]

        def cf(name):
            return getattr(c, name).fmt.frac_bits

        # Coefficients: constants, or registers loadable at run time (applied on the tick).
        if self._runtime_gains:
            gain = {n_: Signal(cfg.coef_bits, name=f"gain_{n_}", init=getattr(c, n_).raw)
                    for n_ in GAIN_NAMES}
            pending = {n_: Signal(cfg.coef_bits, name=f"gain_{n_}_next",
                                  init=getattr(c, n_).raw)
                       for n_ in GAIN_NAMES}
            with m.If(self.gain_write):
                with m.Switch(self.gain_index):
                    for idx_, n_ in enumerate(GAIN_NAMES):
                        with m.Case(idx_):
                            m.d.sync += pending[n_].eq(self.gain_value)
            with m.If(tick):
                m.d.sync += [gain[n_].eq(pending[n_]) for n_ in GAIN_NAMES]

            def coef_of(name):
                return gain[name]
        else:
            def coef_of(name):
                return getattr(c, name).raw

        # --- shared write-back: round, add, saturate ----------------------------------------
        # One rounding shifter, adder and saturator serve every multiply-add; each step selects
        # its shift, addend, sign and bounds. (One unit instead of one per operation: fewer LEs,
        # and the simulators evaluate one chain instead of a dozen.) The product is pre-shifted
        # left by a constant so every shift is >= 1 and the rounding is uniform:
        # floor(x / 2**s + 1/2) == ((x >> (s - 1)) + 1) >> 1.
        wb_ops = [(cf("bt2") + f.u.frac_bits, f.bu),
                  (cf("l1") + f.e.frac_bits, f.z1), (cf("l2") + f.e.frac_bits, f.z2),
                  (cf("l3") + f.e.frac_bits, f.z3), (PF, f.k),
                  (f.gamma.frac_bits + f.k.frac_bits, f.v),
                  (cf("kp_t") + d.fal_p.out_fmt.frac_bits, f.u0),
                  (cf("kd_t") + d.fal_v.out_fmt.frac_bits, f.u0),
                  (cf("inv_bt2") + f.w.frac_bits, f.u)]
        for rom_ in (d.fal_p, d.fal_v):
            wb_ops.append((rom_.slope_fmt.frac_bits + rom_.x_fmt.frac_bits, rom_.out_fmt))
        pre = max(0, max(fmt.frac_bits - pf + 1 for pf, fmt in wb_ops))
        shifts = [pf + pre - fmt.frac_bits for pf, fmt in wb_ops]
        wb_width = max(fmt.width for _, fmt in wb_ops) + 2
        wb_sm1 = Signal(range(max(shifts)))          # shift - 1
        wb_add = Signal(signed(wb_width))
        wb_neg = Signal()
        wb_min = Signal(signed(wb_width))
        wb_max = Signal(signed(wb_width))
        wb_res = Signal(signed(wb_width))
        rounded = (((prod << pre) >> wb_sm1) + 1) >> 1
        m.d.comb += wb_res.eq(clamp(Mux(wb_neg, wb_add - rounded, wb_add + rounded),
                                    wb_min, wb_max))

        def wb(prod_frac, add, fmt, negate=False):
            if (prod_frac, fmt) not in wb_ops:
                raise AssertionError(f"write-back ({prod_frac}, {fmt}) missing from wb_ops")
            m.d.comb += [wb_sm1.eq(prod_frac + pre - fmt.frac_bits - 1), wb_add.eq(add),
                         wb_neg.eq(negate), wb_min.eq(fmt.min_raw), wb_max.eq(fmt.max_raw)]
            return wb_res

        # --- scratch registers ---------------------------------------------------------------
        bu = Signal(shape_of(f.bu))
        z1p = Signal(shape_of(f.z1p))
        z2p = Signal(shape_of(f.z2p))
        e = Signal(shape_of(f.e))
        ep = Signal(shape_of(f.ep))
        ev = Signal(shape_of(f.ev))
        fx = {w: Signal(shape_of(fal_mem[w][2].x_fmt), name=f"fal_{w}_x") for w in "pv"}
        fneg = {w: Signal(name=f"fal_{w}_neg") for w in "pv"}
        fout = {w: Signal(shape_of(fal_mem[w][2].out_fmt), name=f"fal_{w}_out") for w in "pv"}
        u0 = Signal(shape_of(f.u0))
        wq = Signal(shape_of(f.w))

        current = cfg.observer_form == "current"
        ef = f.e.frac_bits

        # ROM addresses follow their source registers combinationally: the source changes only
        # in known steps, so the registered read data is valid from the next cycle on.
        a = cfg.cycloid_lut_bits
        j = phase[PF - a - 1:PF]
        m.d.comb += lut_rd.addr.eq(Mux(j[a], ~j[:a], j[:a]))
        for w in "pv":
            srd, ird, rom = fal_mem[w]
            seg = fx[w] >> rom.seg_shift
            top = len(rom.slope_raw) - 1
            m.d.comb += [srd.addr.eq(Mux(seg > top, top, seg)),
                         ird.addr.eq(Mux(seg > top, top, seg))]

        # ---- pass 1: observer and displacement ----------------------------------------------
        def p1(i, m):
            S, C = m.d.sync, m.d.comb
            if i == 0:
                C += issue(coef_of("bt2"), u)
            elif i == 1:
                S += bu.eq(wb(cf("bt2") + f.u.frac_bits, 0, f.bu))
            elif i == 2:
                t3 = saturate(z3 + bu, f.t3)
                if current:
                    # z1 + z2 + t3/2, summed one fraction bit finer so the halving is exact
                    S += z1p.eq(requant((z1 << 1) + (z2 << 1) + t3, F + 1, f.z1p))
                else:
                    S += z1p.eq(saturate(z1 + z2, f.z1p))
                S += z2p.eq(saturate(z2 + t3, f.z2p))
            elif i == 3:
                if current:
                    S += e.eq(requant((y << F) - z1p, F, f.e))
                else:
                    S += [e.eq(requant(z1 - (st["y_prev"][0] << F), F, f.e)),
                          st["y_prev"][0].eq(y)]
            elif i == 4:
                C += issue(coef_of("l1"), e)
            elif i == 5:
                C += issue(coef_of("l2"), e)
                S += z1.eq(wb(cf("l1") + ef, z1p, f.z1, negate=not current))
            elif i == 6:
                C += issue(coef_of("l3"), e)
                S += z2.eq(wb(cf("l2") + ef, z2p, f.z2, negate=not current))
            elif i == 7:
                S += z3.eq(wb(cf("l3") + ef, z3, f.z3, negate=not current))
                # displacement of this channel for a starting maneuver
                start_cnt = rescale(p, F, 0)
                dsp = saturate(st["tgt_new"][0] - start_cnt, f.d)
                absd = Mux(dsp < 0, -dsp, dsp)
                with m.If(starting):
                    S += [disp.eq(dsp), p.eq(saturate(start_cnt << F, f.p)),
                          st["target"][0].eq(st["tgt_new"][0]),
                          dmax.eq(Mux(absd > dmax, absd, dmax))]

        # ---- global: tf lookup, end-of-profile, LUT read ----------------------------------
        def gl(i, m):
            if i == 0:
                with m.If(starting):
                    # gen.tables.tf_segment_index in hardware: the shift, then the clamp
                    sg = dmax >> tf_segment_shift(cfg)
                    inv = tf_rom[Mux(sg > cfg.tf_segments - 1, cfg.tf_segments - 1, sg)]
                    m.d.sync += [inv_tf.eq(inv), phase.eq(inv >> 1), moving.eq(1)]
            elif i == 1:
                m.d.sync += finishing.eq(moving & phase[PF])
            elif i == 2:
                m.d.sync += gamma.eq(lut_rd.data)

        # ---- pass 2: profile, n-PD, law -----------------------------------------------------
        def p2(i, m):
            S, C = m.d.sync, m.d.comb
            if i == 0:
                C += issue(inv_tf, disp)
                S += v_prev.eq(v)
            elif i == 1:
                with m.If(starting):
                    S += k.eq(wb(PF, 0, f.k))
            elif i == 2:
                C += issue(gamma, k)
            elif i == 3:
                with m.If(moving & ~finishing):
                    S += v.eq(wb(f.gamma.frac_bits + f.k.frac_bits, 0, f.v))
                with m.Else():
                    S += v.eq(0)
                with m.If(finishing):
                    S += p.eq(st["target"][0] << F)
            elif i == 4:
                with m.If(moving & ~finishing):
                    S += p.eq(saturate(p + v, f.p))
            elif i == 5:
                S += [ep.eq(saturate(p - z1, f.ep)), ev.eq(saturate(v - z2, f.ev))]
            elif i == 6:
                for w, err in (("p", ep), ("v", ev)):
                    rom = fal_mem[w][2]
                    x = requant(Mux(err < 0, -err, err), F, rom.x_fmt)
                    S += [fx[w].eq(clamp(x, 0, rom.x_max_raw)), fneg[w].eq(err < 0)]
            elif i == 7:
                pass                      # fal ROM read (addresses follow fx)
            elif i == 8:
                C += issue(fal_mem["p"][0].data, fx["p"])
            elif i == 9:
                C += issue(fal_mem["v"][0].data, fx["v"])
                self._fal_wb(S, "p", fal_mem, fx, fneg, fout, wb)
            elif i == 10:
                self._fal_wb(S, "v", fal_mem, fx, fneg, fout, wb)
            elif i == 11:
                C += issue(coef_of("kp_t"), fout["p"])
            elif i == 12:
                C += issue(coef_of("kd_t"), fout["v"])
                acc = saturate(v - v_prev, f.a) if cfg.feedforward else 0
                S += u0.eq(wb(cf("kp_t") + d.fal_p.out_fmt.frac_bits, acc, f.u0))
            elif i == 13:
                S += u0.eq(wb(cf("kd_t") + d.fal_v.out_fmt.frac_bits, u0, f.u0))
            elif i == 14:
                # a step of its own: chained after the write-back it was the longest path
                wacc = clamp(saturate(u0 - z3, f.w_acc), -d.w_limit_raw, d.w_limit_raw)
                S += wq.eq(rescale(wacc, F, f.w.frac_bits))
            elif i == 15:
                C += issue(coef_of("inv_bt2"), wq)

        # --- sequencer -------------------------------------------------------------------------
        steps = self._steps
        pc = Signal(range(len(steps) + 1))
        ch = Signal(range(max(2, n)))
        busy = Signal()
        p1_start = 1
        g_start = p1_start + self.PASS1_STEPS
        p2_start = g_start + self.GLOBAL_STEPS
        present = p2_start + self.PASS2_STEPS

        with m.If(tick):
            # sample
            m.d.sync += [busy.eq(1), pc.eq(p1_start), ch.eq(0), dmax.eq(0)]
            for i in range(n):
                m.d.sync += st["y"][i].eq(getattr(self, f"sensor_{i}"))
            m.d.sync += [init_tick.eq(~init_done), init_done.eq(1)]
            m.d.sync += starting.eq(start_req & init_done)
            with m.If(start_req & init_done):
                m.d.sync += start_req.eq(self.start)     # a start in this very cycle waits
                for i in range(n):
                    m.d.sync += st["tgt_new"][i].eq(tgt_latch[i])
            with m.If(~init_done):
                for i in range(n):
                    ys = getattr(self, f"sensor_{i}")
                    m.d.sync += [st["z1"][i].eq(ys << F), st["z2"][i].eq(0), st["z3"][i].eq(0),
                                 st["p"][i].eq(ys << F), st["target"][i].eq(ys),
                                 st["v"][i].eq(0), st["v_prev"][i].eq(0), st["u"][i].eq(0),
                                 st["y_prev"][i].eq(ys)]
        with m.Elif(busy):
            m.d.sync += pc.eq(pc + 1)
            with m.Switch(pc):
                for idx in range(p1_start, present):
                    name, i = steps[idx]
                    with m.Case(idx):
                        if name == "p1_rot":
                            with m.If(~init_tick):
                                m.d.sync += rotate()
                            with m.If(ch != n - 1):
                                m.d.sync += [ch.eq(ch + 1), pc.eq(p1_start)]
                            with m.Else():
                                m.d.sync += ch.eq(0)
                        elif name == "p2_rot":
                            # control law write back, then rotate; channel 0's u lands in slot
                            # n-1 because of the rotation (the later assignment wins)
                            ur = wb(cf("inv_bt2") + f.w.frac_bits, 0, f.u)
                            with m.If(~init_tick):
                                m.d.sync += rotate()
                                m.d.sync += st["u"][n - 1].eq(
                                    clamp(ur, -d.u_limit_raw, d.u_limit_raw))
                            with m.If(ch != n - 1):
                                m.d.sync += [ch.eq(ch + 1), pc.eq(p2_start)]
                            with m.Else():
                                m.d.sync += ch.eq(0)
                        else:
                            with m.If(~init_tick):
                                {"p1": p1, "g": gl, "p2": p2}[name.split("_")[0]](i, m)
                with m.Case(present):
                    m.d.sync += busy.eq(0)
                    with m.If(~init_tick):
                        with m.If(moving & ~finishing):
                            m.d.sync += phase.eq(phase + inv_tf)
                        with m.If(finishing):
                            m.d.sync += moving.eq(0)
                    m.d.sync += self.valid.eq(1)
                    m.d.sync += self.moving.eq(Mux(init_tick, moving, moving & ~finishing))
                    for i in range(n):
                        m.d.sync += [
                            getattr(self, f"u_{i}").eq(st["u"][i]),
                            getattr(self, f"ref_{i}").eq(requant(st["p"][i], F, f.ref)),
                            getattr(self, f"z1_{i}").eq(st["z1"][i]),
                            getattr(self, f"z2_{i}").eq(st["z2"][i]),
                            getattr(self, f"z3_{i}").eq(st["z3"][i]),
                        ]
        with m.If(self.valid):
            m.d.sync += self.valid.eq(0)
        return m

    @staticmethod
    def _fal_wb(S, w, fal_mem, fx, fneg, fout, wb):
        srd, ird, rom = fal_mem[w]
        mag = wb(rom.slope_fmt.frac_bits + rom.x_fmt.frac_bits, ird.data, rom.out_fmt)
        S += fout[w].eq(Mux(fneg[w], -mag, mag))
