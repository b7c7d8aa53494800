"""Our MULT18X18D model (``sim/gls/models/ecp5_mult18x18d.v``) on its own: the 36-bit product
of every signedness combination against Python's integers, on Icarus, with operands at the
corners (0, 1, -1, the extremes) and at random."""

import random
import subprocess

from sim.gls.netlist import OUR_MODELS


def _signed(x, bits=18):
    return x - (1 << bits) if x >> (bits - 1) else x


def _cases():
    rng = random.Random(7)
    corners = [0, 1, 2, 0x1FFFF, 0x20000, 0x3FFFF, 0x20001, 0x15555]
    pairs = [(a, b) for a in corners for b in corners]
    pairs += [(rng.getrandbits(18), rng.getrandbits(18)) for _ in range(300)]
    return [(a, b, sa, sb) for a, b in pairs for sa in (0, 1) for sb in (0, 1)]


def test_mult18x18d_model_equals_the_product(build_root):
    run = build_root / "mult18x18d_model"
    run.mkdir(parents=True, exist_ok=True)
    cases = _cases()
    (run / "cases.hex").write_text("".join(f"{sa:01x}{sb:01x}{a:05x}{b:05x}\n"
                                           for a, b, sa, sb in cases))
    bits = ", ".join(f".A{i}(a[{i}]), .B{i}(b[{i}])" for i in range(18))
    outs = ", ".join(f".P{i}(p[{i}])" for i in range(36))
    (run / "tb.v").write_text(f"""module tb;
  reg [47:0] mem [0:{len(cases) - 1}];
  reg [17:0] a, b; reg sa, sb; wire [35:0] p; integer k, fd;
  MULT18X18D dut ({bits}, {outs}, .SIGNEDA(sa), .SIGNEDB(sb), .SOURCEA(1'b0),
                  .SOURCEB(1'b0));
  initial begin
    $readmemh("cases.hex", mem); fd = $fopen("out.txt", "w");
    for (k = 0; k < {len(cases)}; k = k + 1) begin
      {{sa, sb, a, b}} = {{mem[k][44], mem[k][40], mem[k][37:20], mem[k][17:0]}};
      #1 $fdisplay(fd, "%h", p);
    end
    $fclose(fd); $finish;
  end
endmodule
""")
    subprocess.run(["iverilog", "-g2012", "-o", "tb.vvp", "-s", "tb", "tb.v",
                    str(OUR_MODELS["ecp5"][0])], cwd=run, check=True, capture_output=True)
    subprocess.run(["vvp", "-n", "tb.vvp"], cwd=run, check=True, capture_output=True)
    got = [int(x, 16) for x in (run / "out.txt").read_text().split()]
    want = [((_signed(a) if sa else a) * (_signed(b) if sb else b)) & ((1 << 36) - 1)
            for a, b, sa, sb in cases]
    assert len(got) == len(cases)
    assert got == want


def test_mult18x18d_model_refuses_a_registered_mode(build_root):
    run = build_root / "mult18x18d_model"
    run.mkdir(parents=True, exist_ok=True)
    (run / "tb_reg.v").write_text('module tb; MULT18X18D #(.REG_OUTPUT_CLK("CLK0")) dut (); '
                                  'endmodule\n')
    subprocess.run(["iverilog", "-g2012", "-o", "tb_reg.vvp", "-s", "tb", "tb_reg.v",
                    str(OUR_MODELS["ecp5"][0])], cwd=run, check=True, capture_output=True)
    res = subprocess.run(["vvp", "-n", "tb_reg.vvp"], cwd=run, capture_output=True, text=True)
    assert "registered modes are not modelled" in res.stdout + res.stderr
