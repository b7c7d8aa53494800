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

The pass relies on the shape of Amaranth's (Yosys's) Verilog: one module per elaborated block,
registers assigned only in ``always @(posedge clk)`` blocks, memory writes as
``if (EN) MEM[ADDR] <= DATA;``. Anything else in a gated block's module (another clock, an
unconditional memory write, an assignment it cannot parse) makes it raise instead of building
a model that might be wrong.
"""

from __future__ import annotations

import re

__all__ = ["GATED_GROUPS", "INPUT_CLOCK", "gate_blocks"]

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


def _changed_terms(mod: _Module) -> tuple[list[str], list[str]]:
    """Declarations and the 'changed at the last edge' terms of ``mod``'s own state."""
    decls, terms = [], []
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
                terms.append(f"({ref} != {prev})")
                names.append(name)
    return decls, terms


def _gate_subtree(modules: dict, type_name: str, done: dict) -> str:
    """Give module ``type_name`` (and the modules inside it) an output ``\\gate$changed``:
    some register or memory of the subtree changed at the last clock edge. Returns its name."""
    out = _escaped("gate$changed")
    if type_name in done:
        return out
    mod = modules[type_name]
    decls, terms = _changed_terms(mod)
    body = mod.body
    for child_type, child_name, conns in mod.instances:
        if child_type not in modules:
            raise ValueError(f"module {child_type} (instance {child_name}) is not in the file")
        _gate_subtree(modules, child_type, done)
        wire = _escaped(f"gchild${_bare(child_name)}")
        decls.append(f"  wire {wire};")
        old = f"  {mod_inst_head(child_type, child_name, body)}\n{conns}"
        new = old.replace(conns, f"    .{out}({wire}),\n{conns}", 1)
        body = body.replace(old, new, 1)
        terms.append(wire)
    decls.append(f"  output {out};")
    # public: Verilator keeps the wire a variable, computed when the block's registers change
    # (on its own clock), instead of inlining the comparisons into the enable that every clk
    # edge recomputes.
    decls.append(f"  wire {out} /*verilator public_flat_rd*/;")
    expr = " | ".join(terms) if terms else "1'b0"
    decls.append(f"  assign {out} = {expr};")
    mod.body = body + "\n".join(decls) + "\n"
    mod.ports = mod.ports + f", {out}"
    done[type_name] = True
    return out


def mod_inst_head(child_type: str, child_name: str, body: str) -> str:
    """The instantiation line of ``child_name`` in ``body`` (as the emitter spaced it)."""
    m = re.search(r"^  (" + re.escape(child_type) + r"\s+" + re.escape(child_name) + r"\s*\()$",
                  body, re.M)
    if not m:
        raise ValueError(f"instance {child_name} not found")
    return m.group(1)


def gate_blocks(text: str, top: str, groups=GATED_GROUPS) -> str:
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
            changed = _gate_subtree(modules, child_type, done)
            cmap = _connections(conns)
            if cmap.get("clk") != "clk ":
                raise ValueError(f"block {block!r} is not clocked by clk")
            wire = _escaped(f"gchanged${block}")
            terms.append(wire)
            decls.append(f"  wire {wire} /*verilator public_flat_rd*/;")
            for port, expr in cmap.items():
                d = child.decls.get(port)
                if d is None:
                    raise ValueError(f"block {block!r}: port {port} is not declared")
                if d.group(1) != "input" or port == "clk" or expr in internal:
                    continue
                # The block sees its inputs through these registers: they take the drivers'
                # values (an edge of gclk_inputs) before each edge of the block's clock, so
                # they always equal the drivers when the block's logic is read, and change
                # only when the block gets an edge.
                held = _escaped(f"gin${block}${_bare(port)}")
                decls += [f"  reg {d.group(2) or ''}{d.group(3) or ''}{held};",
                          f"  always @(posedge {iclk}) {held} <= {expr} ;"]
                terms.append(f"({expr} != {held})")
                conns = re.sub(r"^    \." + re.escape(port) + r"\s*\(.*\)(,?)$",
                               lambda m, p=port, v=held: f"    .{p} ({v}){m.group(1)}", conns,
                               count=1, flags=re.M)
            new_conns = conns.replace("    .clk(clk)", f"    .clk({gclk})", 1)
            new_conns = f"    .{changed}({wire}),\n" + new_conns
            root.body = root.body.replace(original, f"  {head}\n{new_conns}", 1)
        decls.append(f"  assign {gate} = {' | '.join(terms)};")
        new_ports += [gclk, gate]
    root.body = root.body + "\n".join(decls) + "\n"
    root.ports = root.ports + ", " + ", ".join(new_ports)
    return _MODULE_RE.sub(lambda m: modules[m.group(1).strip()].text(), text)
