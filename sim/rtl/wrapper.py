"""A Verilog wrapper that gives a core a free-running clock inside the HDL.

Generating the clock in the simulator (instead of from cocotb) removes a Python round trip per
clock edge; on Icarus this is the difference between ~1.6k and ~6k cycles per second for the core.
The wrapper holds ``rst`` high until the test releases it. It has the core's ports (minus
``clk``) as top-level nets of the same names, so a cocotb test addresses ``dut.<port>`` exactly
as it would on the bare core.
"""

import pathlib

__all__ = ["write_clock_wrapper"]


def write_clock_wrapper(ports, core_name, path, period_ns=20):
    """Write ``<core_name>_tb`` with a clock of ``period_ns`` around ``core_name``."""
    lines = ["`timescale 1ns/1ps", f"module {core_name}_tb;",
             "  reg clk = 1'b0;", f"  always #{period_ns / 2:g} clk = ~clk;"]
    conns = [".clk(clk)"]
    for p in ports:
        if p["name"] == "clk":
            continue
        kind = "reg" if p["direction"] == "in" else "wire"
        sign = " signed" if p["signed"] else ""
        rng = f" [{p['width'] - 1}:0]" if p["width"] > 1 else ""
        # rst starts asserted: besides being the sane power-up state, Icarus runs this design
        # about 3x slower when rst is low from time 0 (measured, cause not investigated).
        init = (" = 1" if p["name"] == "rst" else " = 0") if kind == "reg" else ""
        lines.append(f"  {kind}{sign}{rng} {p['name']}{init};")
        conns.append(f".{p['name']}({p['name']})")
    lines.append(f"  {core_name} dut ({', '.join(conns)});")
    lines.append("endmodule")
    path = pathlib.Path(path)
    path.write_text("\n".join(lines) + "\n")
    return path
