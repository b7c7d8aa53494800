"""Clock gating for simulation: the emitted board with its idle blocks clocked only when needed.

Every block of :class:`hdl.board.BoardTop` is clocked by ``clk`` on every cycle, and Verilator
evaluates the next-state logic of all of them on every rising edge, although most are idle
most of the time (the core computes for about a hundred of the 2,400 cycles of a period, the
SPI reader for a tenth of it, the link blocks only while bytes come and go). This module
rewrites the emitted Verilog (a simulation build only; the gateware is untouched) so that each
group of block instances of the top module (:data:`GATED_GROUPS`) gets a clock of its own, the
top-level input ``gclk_<group>``, and reports on the top-level output ``gate_<group>`` whether
its next edge is needed. The C++ driver (:mod:`sim.rtl.board_harness`) raises ``gclk_<group>``
together with ``clk`` exactly when ``gate_<group>`` is high before the edge, like an integrated
clock-gating cell. Verilator puts each group's logic under a trigger of its own and skips it
on the edges the group does not get.

A gated block reads each input that comes from outside its group through a register (clock
``gclk_inputs``) that takes the driver's value just before any gated edge (the driver pulses
``gclk_inputs`` alone first, when some group's enable is high). The register equals its
driver whenever the block is read: it differs only after the driver changed, and then the
group's enable is high (below), so the register is refreshed before the edge. What the
register buys is that Verilator evaluates the block's logic only when the register or the
block's own registers change, instead of on every ``clk`` edge because its inputs are driven
from ``clk``'s registers.

Why the skipped edges change nothing. A group of blocks is a deterministic machine: its next
state and its outputs are functions of its state ``S`` (every register and memory word of its
blocks and of the blocks inside them) and of its inputs ``I`` (the nets its blocks read that no
block of the group drives). ``gate_<group>`` is low only when the group's last edge left ``S``
unchanged (``S = f(S, I')``) *and* its inputs now equal the inputs ``I'`` that edge sampled
(the input registers hold ``I'``). Then the next edge would compute ``f(S, I') = S`` again, so
skipping it leaves every register, memory word and output as the cycle-by-cycle run has them,
and by induction every later skipped edge too; the first edge where the inputs differ or where
the state moved is clocked. "Unchanged" is checked conservatively: each register is compared
with a copy taken at the group's last edge, and a memory counts as changed whenever its write
enable was high at that edge (whatever was written). Before a group's first edge its enable is
high.

Closed-form skips (:func:`skip_counters`, run before :func:`gate_blocks`). Between the
events of a control period almost nothing moves but a few counters (the control-period phase,
the PWM counter, the UART bit timers, the SPI frame's bit timer). The pass lets the driver load
each of them with the value it would reach K cycles later (inputs ``skip`` and
``skipval_<name>``), shows their values (``count_<name>``), and reports whether any other
register outside the gated groups changed at the last edge (``gate_rest``); with
``exclude``, :func:`gate_blocks` gives each group an enable without the counters' changes
(``gate_<group>_nc``). The driver skips only after an ordinary edge that changed no register
but the counters, with the inputs steady, and only as far as no counter reaches a value its
logic compares it with (the pass collects those constants and refuses any other read of a
counter); then every skipped edge would have computed the same registers again, and the
counters would have stepped as they did at that edge. The full argument, with the pin models'
part, is in ``docs/board_sim_speed.md``.

The pass relies on the shape of Amaranth's (Yosys's) Verilog: one module per elaborated block,
registers assigned only in ``always @(posedge clk)`` blocks, memory writes as
``if (EN) MEM[ADDR] <= DATA;``. Anything else in a gated block's module (another clock, an
unconditional memory write, an assignment it cannot parse) makes it raise instead of building
a model that might be wrong.
"""

from __future__ import annotations

import re

__all__ = ["GATED_GROUPS", "INPUT_CLOCK", "OBSERVED", "REST_BLOCKS", "SKIP_COUNTERS",
           "SKIP_PORT_BITS", "gate_blocks", "skip_counters"]

#: The top module's block instances that get a gated clock, one clock per group (a block is
#: clocked whenever its group is; fewer clocks, fewer triggers for Verilator's scheduler to
#: check on every edge). The PWM and the UARTs stay on ``clk``: the PWM's counter moves on
#: every cycle, and a UART's bit counter on every cycle of a byte, which during a log readout
#: is every cycle (a gated block that changes on every edge costs more than an ungated one).
GATED_GROUPS = {"core": ("core",), "sensor": ("adc", "watchdog"),
                "link": ("logger", "dispatch", "parser", "framer")}
#: The clock of the registers that hold the gated blocks' inputs.
INPUT_CLOCK = "gclk_inputs"

_ID = r"(?:\\\S+ |[A-Za-z_][A-Za-z0-9_$]*)"
_MODULE_RE = re.compile(r"^module (" + _ID + r")\s*\((.*?)\);\n(.*?)^endmodule\n?",
                        re.S | re.M)
_DECL_RE = re.compile(r"^  (input|output) (signed )?(\[\d+:\d+\] )?(" + _ID + r")\s*;$", re.M)
_REG_RE = re.compile(r"^  reg (signed )?(\[\d+:\d+\] )?(" + _ID + r")\s*(\[\d+:\d+\])?"
                     r"\s*(?:=[^;]*)?;$", re.M)
_INST_RE = re.compile(r"^  (" + _ID + r")\s+(" + _ID + r")\s*\(\n(.*?)^  \);\n", re.S | re.M)
_CONN_RE = re.compile(r"^\s*\.(" + _ID + r")\s*\((.*)\),?$")
_ALWAYS_RE = re.compile(r"^  always @\(posedge clk\)( begin\n(.*?)^  end\n|\n(.*?;)\n)",
                        re.S | re.M)
_ASSIGN_RE = re.compile(r"^\s*(" + _ID + r")\s*(\[.*\])?\s*<=")


def _bare(name: str) -> str:
    """An identifier without the escape: ``\\$81 `` -> ``$81``."""
    return name[1:].rstrip() if name.startswith("\\") else name


def _escaped(name: str) -> str:
    return "\\" + name + " "


class _Module:
    def __init__(self, name, ports, body):
        self.name, self.ports, self.body = name, ports, body
        self.decls = {m.group(4).strip(): m for m in _DECL_RE.finditer(body)}
        self.regs = {m.group(3).strip(): m for m in _REG_RE.finditer(body)}
        self.instances = [(t.strip(), i.strip(), c) for t, i, c in _INST_RE.findall(body)]

    def text(self):
        return f"module {self.name}({self.ports});\n{self.body}endmodule\n"


def _parse(text: str) -> dict:
    modules = {}
    for m in _MODULE_RE.finditer(text):
        modules[m.group(1).strip()] = _Module(m.group(1), m.group(2), m.group(3))
    if not modules:
        raise ValueError("no Verilog module found")
    return modules


def _connections(conn_text: str) -> dict:
    out = {}
    for line in conn_text.splitlines():
        if not line.strip():
            continue
        m = _CONN_RE.match(line)
        if not m:
            raise ValueError(f"cannot parse the port connection {line.strip()!r}")
        out[m.group(1).strip()] = m.group(2).strip() + " "   # an escaped name ends in a space
    return out


def _changed_terms(mod: _Module, exclude=()) -> tuple[list[str], list[str], list[str]]:
    """Declarations and the 'changed at the last edge' terms of ``mod``'s own state: those of
    the registers not named in ``exclude``, and those of the registers named there."""
    decls, terms, excluded = [], [], []
    if re.search(r"@\((?!posedge clk\))[^*]", mod.body):
        raise ValueError(f"module {mod.name.strip()} has logic on another event than "
                         f"posedge clk")
    names = []
    for block in _ALWAYS_RE.finditer(mod.body):
        stmts = (block.group(2) or block.group(3)).splitlines()
        for k, line in enumerate(stmts):
            s = line.strip()
            if not s or s in ("end", "begin") or s.startswith("if (") and s.endswith("begin"):
                continue
            if s.startswith("if (") and not s.endswith(";"):
                continue
            m = _ASSIGN_RE.match(line)
            if not m:
                raise ValueError(f"module {mod.name.strip()}: cannot parse {s!r}")
            name = m.group(1).strip()
            reg = mod.regs.get(name)
            if reg is None:
                raise ValueError(f"module {mod.name.strip()}: {name} is assigned at the clock "
                                 f"edge but not declared as a reg")
            if reg.group(4):          # a memory: changed whenever its write enable was high
                cond = stmts[k - 1].strip() if k else ""
                if m.group(2) is None or not (cond.startswith("if (") and cond.endswith(")")):
                    raise ValueError(f"module {mod.name.strip()}: the write of memory {name} "
                                     f"is not of the form 'if (EN) MEM[ADDR] <= DATA;'")
                wrote = _escaped(f"gwrote${_bare(name)}${len(names)}")
                decls.append(f"  reg {wrote} = 1'b1;")
                decls.append(f"  always @(posedge clk) {wrote} <= |({cond[4:-1]});")
                terms.append(wrote)
                names.append(name)
            elif name not in names:
                if m.group(2) is not None:
                    raise ValueError(f"module {mod.name.strip()}: part-select write of {name}")
                prev = _escaped(f"gprev${_bare(name)}")
                decls.append(f"  reg {reg.group(1) or ''}{reg.group(2) or ''}{prev};")
                ref = name + " "          # an escaped name ends in a space
                decls.append(f"  always @(posedge clk) {prev} <= {ref};")
                (excluded if name in exclude else terms).append(f"({ref} != {prev})")
                names.append(name)
    return decls, terms, excluded


def _gate_subtree(modules: dict, type_name: str, done: dict, exclude=None) -> tuple[str, str]:
    """Give module ``type_name`` (and the modules inside it) the outputs ``\\gate$changed``
    (some register or memory of the subtree changed at the last clock edge) and
    ``\\gate$changed_nc`` (the same with the registers of each module type ``t`` named in
    ``exclude[t]`` left out: the skip counters). Returns their names."""
    out, out_nc = _escaped("gate$changed"), _escaped("gate$changed_nc")
    if type_name in done:
        return out, out_nc
    exclude = {} if exclude is None else exclude
    mod = modules[type_name]
    decls, terms, counted = _changed_terms(mod, exclude.get(type_name, ()))
    terms_nc, terms = list(terms), terms + counted
    body = mod.body
    for child_type, child_name, conns in mod.instances:
        if child_type not in modules:
            raise ValueError(f"module {child_type} (instance {child_name}) is not in the file")
        _gate_subtree(modules, child_type, done, exclude)
        wire, wire_nc = (_escaped(f"gchild{k}${_bare(child_name)}") for k in ("", "nc"))
        decls += [f"  wire {wire};", f"  wire {wire_nc};"]
        old = f"  {mod_inst_head(child_type, child_name, body)}\n{conns}"
        new = old.replace(conns, f"    .{out}({wire}),\n    .{out_nc}({wire_nc}),\n{conns}", 1)
        body = body.replace(old, new, 1)
        terms.append(wire)
        terms_nc.append(wire_nc)
    # public: Verilator keeps the wire a variable, computed when the block's registers change
    # (on its own clock), instead of inlining the comparisons into the enable that every clk
    # edge recomputes.
    for name, ts in ((out, terms), (out_nc, terms_nc)):
        expr = " | ".join(ts) if ts else "1'b0"
        decls += [f"  output {name};", f"  wire {name} /*verilator public_flat_rd*/;",
                  f"  assign {name} = {expr};"]
    mod.body = body + "\n".join(decls) + "\n"
    mod.ports = mod.ports + f", {out}, {out_nc}"
    done[type_name] = True
    return out, out_nc


def mod_inst_head(child_type: str, child_name: str, body: str) -> str:
    """The instantiation line of ``child_name`` in ``body`` (as the emitter spaced it)."""
    m = re.search(r"^  (" + re.escape(child_type) + r"\s+" + re.escape(child_name) + r"\s*\()$",
                  body, re.M)
    if not m:
        raise ValueError(f"instance {child_name} not found")
    return m.group(1)


def gate_blocks(text: str, top: str, groups=GATED_GROUPS, exclude=None) -> str:
    """Rewrite the emitted board ``text`` so that the top module's blocks in ``groups`` are
    clock-gated, one clock per group.

    Parameters
    ----------
    text : str
        Verilog from :func:`amaranth.back.verilog.convert` of the board.
    top : str
        The top module's name.
    groups : dict
        Group name -> instance names in the top module (an instance named ``uart_rx$133``
        matches ``uart_rx``). Group ``g`` gets the top-level ports ``gclk_g`` (its clock) and
        ``gate_g`` (its enable: some member's); every group shares ``gclk_inputs``, the clock
        of the registers that hold the gated blocks' inputs.
    exclude : dict or None
        Module type -> the skip counters among its registers (:func:`skip_counters`' second
        result). With it every group also gets ``gate_g_nc``: its enable with those counters'
        changes left out (the driver may then clock the group in a skip). The counters' skip
        ports (``\\gskip``, ``\\gskipval$...``) pass into the blocks unregistered.

    Returns
    -------
    str
        The rewritten Verilog.
    """
    modules = _parse(text)
    if top not in modules:
        raise ValueError(f"top module {top} not in the file")
    root = modules[top]
    done = {}
    iclk = INPUT_CLOCK
    decls = [f"  input {iclk};", f"  wire {iclk};"]
    new_ports = [iclk]
    for group, blocks in groups.items():
        gclk, gate = f"gclk_{group}", f"gate_{group}"
        start = _escaped(f"gstart${group}")
        terms = [start]
        terms_nc = [start]
        decls += [f"  input {gclk};", f"  wire {gclk};", f"  output {gate};", f"  wire {gate};",
                  f"  reg {start} = 1'b1;", f"  always @(posedge {gclk}) {start} <= 1'b0;"]
        members = []
        for block in blocks:
            found = [(t, i, c) for t, i, c in root.instances
                     if _bare(i) == block or _bare(i).startswith(block + "$")]
            if len(found) != 1:
                raise ValueError(f"block {block!r}: {len(found)} instances in {top}")
            members.append((block, *found[0]))
        # Nets driven by a member's output: seen from the group as a whole they are internal
        # (they change only when a member's registers or held inputs do), so a member reads
        # them directly, not through an input register, and they need no comparison.
        internal = set()
        for _, child_type, _, conns in members:
            for port, expr in _connections(conns).items():
                d = modules[child_type].decls.get(port)
                if d is not None and d.group(1) == "output":
                    internal.add(expr)
        for block, child_type, child_name, conns in members:
            head = mod_inst_head(child_type, child_name, root.body)
            original = f"  {head}\n{conns}"
            child = modules[child_type]
            changed, changed_nc = _gate_subtree(modules, child_type, done, exclude)
            cmap = _connections(conns)
            if cmap.get("clk") != "clk ":
                raise ValueError(f"block {block!r} is not clocked by clk")
            wire, wire_nc = (_escaped(f"gchanged{k}${block}") for k in ("", "nc"))
            terms.append(wire)
            terms_nc.append(wire_nc)
            decls += [f"  wire {wire} /*verilator public_flat_rd*/;",
                      f"  wire {wire_nc} /*verilator public_flat_rd*/;"]
            for port, expr in cmap.items():
                d = child.decls.get(port)
                if d is None:
                    raise ValueError(f"block {block!r}: port {port} is not declared")
                if (d.group(1) != "input" or port == "clk" or expr in internal
                        or _bare(port).startswith("gskip")):
                    continue
                # The block sees its inputs through these registers: they take the drivers'
                # values (an edge of gclk_inputs) before each edge of the block's clock, so
                # they always equal the drivers when the block's logic is read, and change
                # only when the block gets an edge.
                held = _escaped(f"gin${block}${_bare(port)}")
                decls += [f"  reg {d.group(2) or ''}{d.group(3) or ''}{held};",
                          f"  always @(posedge {iclk}) {held} <= {expr} ;"]
                terms.append(f"({expr} != {held})")
                terms_nc.append(terms[-1])
                conns = re.sub(r"^    \." + re.escape(port) + r"\s*\(.*\)(,?)$",
                               lambda m, p=port, v=held: f"    .{p} ({v}){m.group(1)}", conns,
                               count=1, flags=re.M)
            new_conns = conns.replace("    .clk(clk)", f"    .clk({gclk})", 1)
            new_conns = f"    .{changed}({wire}),\n    .{changed_nc}({wire_nc}),\n" + new_conns
            root.body = root.body.replace(original, f"  {head}\n{new_conns}", 1)
        decls.append(f"  assign {gate} = {' | '.join(terms)};")
        new_ports += [gclk, gate]
        if exclude is not None:
            decls += [f"  output {gate}_nc;", f"  wire {gate}_nc;",
                      f"  assign {gate}_nc = {' | '.join(terms_nc)};"]
            new_ports.append(f"{gate}_nc")
    root.body = root.body + "\n".join(decls) + "\n"
    root.ports = root.ports + ", " + ", ".join(new_ports)
    return _MODULE_RE.sub(lambda m: modules[m.group(1).strip()].text(), text)


#: The counters that move while the rest of the design stands still, which the driver may
#: advance over many cycles in one edge (:func:`skip_counters`): name -> (the instance path
#: from the top module to the block that holds the register, ``None`` for the top module
#: itself; the register). The SPI frame's bit timer is inside the gated ``sensor`` group: in a
#: skip that group is clocked (its enable without the timer's changes is low).
SKIP_COUNTERS = {"phase": (None, "phase"), "pwm": ("pwm", "counter"),
                 "uart_tx": ("uart_tx", "timer"), "uart_rx": ("uart_rx", "timer"),
                 "spi": ("adc.frame", "timer")}
#: The blocks outside the gated groups whose registers (the counters left out) take part in
#: the "the rest changed" output ``gate_rest``; with the top module's own registers they are
#: every register that no gated group holds.
REST_BLOCKS = ("pwm", "uart_tx", "uart_rx")
#: Registers a counter's events depend on, exposed as top-level outputs ``obs_<block>_<reg>``:
#: the PWM's compare value ``on_<i>`` (its gate command flips where ``counter + 1 == on_<i>``).
OBSERVED = {"pwm": r"on_\d+"}
#: Width of the top-level skip ports (``skipval_*``, ``count_*``, ``obs_*``) and of the
#: driver's values for them: a wider register would be cut, so the pass refuses it.
SKIP_PORT_BITS = 32


def _port_width(width: str, what: str) -> str:
    """``width`` (a declaration's ``[msb:lsb] ``, or empty for one bit) if the skip ports
    can carry it (:data:`SKIP_PORT_BITS`), else raise."""
    m = re.fullmatch(r"\[(\d+):(\d+)\] ", width)
    bits = int(m.group(1)) - int(m.group(2)) + 1 if m else 1
    if bits > SKIP_PORT_BITS:
        raise ValueError(f"{what} is {bits} bits wide: the skip ports carry at most "
                         f"{SKIP_PORT_BITS}")
    return width


def _counter_events(mod: _Module, reg: str) -> list[int]:
    """The values of counter ``reg`` at which an expression of ``mod`` that reads it changes
    value: the constants it is compared with (``! X`` and ``| X`` compare with 0).

    Allowed reads: ``X == C``, ``! X``, ``| X``, ``X + 1`` and ``X - 1`` (the step, and for the
    PWM the next count that its compare reads: :data:`OBSERVED`), and a process's
    ``\\$k = X;`` (the counter holds). Any other read raises: it could change value at a count
    the driver does not know about.
    """
    x = re.escape(reg)
    uses = re.compile(r"(?<![\w$\\.])" + x + r"(?![\w$\[])")
    events = set()
    for line in mod.body.splitlines():
        s = line.strip()
        if not uses.search(s) or re.match(r"^(reg|wire|output|input)\b", s):
            continue
        if re.match(r"^" + x + r"\s*<= ", s):
            continue                      # its own update
        m = re.match(r"^(?:assign )?(?:\\\S+|[\w$]+)\s+= (.*);$", s)
        rhs = m.group(1).strip() if m else ""
        if rhs == reg or re.fullmatch(x + r" [+-] 1'h1", rhs):
            continue
        c = re.fullmatch(x + r" == \d+'h([0-9a-f]+)", rhs)
        if c:
            events.add(int(c.group(1), 16))
        elif rhs in (f"! {reg}", f"| {reg}"):
            events.add(0)
        else:
            raise ValueError(f"module {mod.name.strip()}: counter {reg} is read by {s!r}, "
                             f"which is not a comparison with a constant")
    return sorted(events)


def _find_instance(mod: _Module, block: str, where: str):
    found = [(t, i, c) for t, i, c in mod.instances
             if _bare(i) == block or _bare(i).startswith(block + "$")]
    if len(found) != 1:
        raise ValueError(f"block {block!r}: {len(found)} instances in {where}")
    return found[0]


def _add_connections(mod: _Module, instance, conns) -> None:
    """Prepend port connections ``conns`` to ``instance`` (from :attr:`_Module.instances`) in
    ``mod``."""
    child_type, child_name, _ = instance
    head = mod_inst_head(child_type, child_name, mod.body)   # raises if it is not there
    new = "".join(f"    {c},\n" for c in conns)
    mod.body = mod.body.replace(f"  {head}\n", f"  {head}\n{new}", 1)


def skip_counters(text: str, top: str, counters=SKIP_COUNTERS, rest=REST_BLOCKS,
                  observed=OBSERVED) -> tuple[str, dict, dict]:
    """Rewrite the emitted board ``text`` so that the driver can advance ``counters`` over many
    cycles in one clock edge (run it before :func:`gate_blocks`).

    Each counter register ``X`` gets ``X <= skip ? skipval_<name> : <its update>``, with the
    top-level inputs ``skip`` and ``skipval_<name>`` and the top-level output ``count_<name>``
    (its value), passed through the blocks on its instance path (``"adc.frame"``: instance
    ``frame`` of instance ``adc`` of the top module). The top-level output ``gate_rest`` is
    high when some register of the top module or of the ``rest`` blocks (their sub-blocks
    included, the counters left out) changed at the last ``clk`` edge; ``obs_<block>_<reg>``
    shows the ``observed`` registers.

    Returns
    -------
    (str, dict, dict)
        The rewritten Verilog; per counter, the constants its module compares it with
        (:func:`_counter_events`); per module type, its counter registers (the ``exclude`` of
        :func:`gate_blocks`).
    """
    modules = _parse(text)
    if top not in modules:
        raise ValueError(f"top module {top} not in the file")
    root = modules[top]
    decls, ports, events = ["  input skip;", "  wire skip;"], ["skip"], {}
    exclude = {}
    for name, (path, reg) in counters.items():
        chain = []                           # (module holding the instance, the instance)
        mod = root
        for block in (path.split(".") if path else []):
            inst = _find_instance(mod, block, mod.name.strip())
            chain.append((mod, inst))
            mod = modules[inst[0]]
        r = mod.regs.get(reg)
        if r is None or r.group(4):
            raise ValueError(f"counter {name}: {reg} is not a register of {mod.name.strip()}")
        width = _port_width(r.group(2) or "", f"counter {name} ({reg})")
        update = re.compile(r"^(  always @\(posedge clk\)\n    " + re.escape(reg)
                            + r" <= )(.*);$", re.M)
        if len(update.findall(mod.body)) != 1:
            raise ValueError(f"counter {name}: {reg} is not assigned once, alone, at posedge clk")
        events[name] = _counter_events(mod, reg)
        val, cnt = f"skipval_{name}", f"count_{name}"
        sel, sval, gcount = "skip ", val + " ", cnt + " "
        if chain:
            sel, sval = _escaped("gskip"), _escaped(f"gskipval${reg}")
            gcount = _escaped(f"gcount${reg}")
            exclude.setdefault(mod.name.strip(), set()).add(reg)
        outer = ("skip", val, cnt)
        for holder, inst in chain:
            _add_connections(holder, inst, [f".{sel}({outer[0]})", f".{sval}({outer[1]})",
                                            f".{gcount}({outer[2]})"])
            inner = modules[inst[0]]
            if sel.strip() not in inner.ports:
                inner.ports += f", {sel}"
                inner.body += f"  input {sel};\n  wire {sel};\n"
            inner.ports += f", {sval}, {gcount}"
            inner.body += (f"  input {width}{sval};\n  wire {width}{sval};\n"
                           f"  output {width}{gcount};\n  wire {width}{gcount};\n")
            outer = (sel, sval, gcount)
        mod.body = update.sub(lambda m, s=sel, v=sval: f"{m.group(1)}{s} ? {v} : {m.group(2)};",
                              mod.body)
        mod.body += f"  assign {gcount} = {reg} ;\n"
        decls += [f"  input {width}{val};", f"  wire {width}{val};",
                  f"  output {width}{cnt};", f"  wire {width}{cnt};"]
        ports += [val, cnt]
    for block, pattern in observed.items():
        inst = _find_instance(root, block, top)
        mod = modules[inst[0]]
        names = sorted(n for n in mod.regs if re.fullmatch(pattern, n))
        if not names:
            raise ValueError(f"block {block!r} has no register matching {pattern!r}")
        conns = []
        for reg in names:
            width = _port_width(mod.regs[reg].group(2) or "", f"observed register {reg}")
            inner, outer = _escaped(f"gobs${reg}"), f"obs_{block}_{reg}"
            mod.ports += f", {inner}"
            mod.body += (f"  output {width}{inner};\n  wire {width}{inner};\n"
                         f"  assign {inner} = {reg} ;\n")
            conns.append(f".{inner}({outer})")
            decls += [f"  output {width}{outer};", f"  wire {width}{outer};"]
            ports.append(outer)
        _add_connections(root, inst, conns)
    # "the rest changed at the last edge": the top module's own registers and the rest blocks'
    own_decls, terms, _ = _changed_terms(root, {r for p, r in counters.values() if not p})
    done = {}
    for block in rest:
        inst = _find_instance(root, block, top)
        changed, changed_nc = _gate_subtree(modules, inst[0], done, exclude)
        wire, unused = _escaped(f"grest${block}"), _escaped(f"grestall${block}")
        decls += [f"  wire {wire};", f"  wire {unused};"]
        _add_connections(root, inst, [f".{changed_nc}({wire})", f".{changed}({unused})"])
        terms.append(wire)
    expr = " | ".join(terms) if terms else "1'b0"
    decls += own_decls + ["  output gate_rest;", "  wire gate_rest;",
                          f"  assign gate_rest = {expr};"]
    ports.append("gate_rest")
    root.body = root.body + "\n".join(decls) + "\n"
    root.ports = root.ports + ", " + ", ".join(ports)
    text = _MODULE_RE.sub(lambda m: modules[m.group(1).strip()].text(), text)
    return text, events, {t: sorted(r) for t, r in exclude.items()}
