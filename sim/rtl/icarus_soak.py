"""Long equality runs on Icarus with no Python in the loop (the Icarus half of ``make soak``).

The cocotb bench (``tests/tb/core_tb.py``) wakes Python at every tick; on the compact core that
halves Icarus's rate (measured: 50 ticks/s under cocotb against ~96 ticks/s for Icarus alone,
101 cycles per tick, load 3.6 on 2 cores). Here the integer model runs first, in Python: it
draws the stimulus (:func:`gen.stimulus.make_stimulus`; the ``loop`` mode's toy plant is fed the
model's outputs, which equal the RTL's as long as they agree, and the first tick where they do
not is reported either way) and computes every output of every tick. One row per tick (start
flag, targets, sensors, expected outputs) goes to a ``$readmemh`` file; a plain Verilog bench
drives the bare core (:class:`hdl.core.AdrcCore`, ``python -m hdl.emit --bare``) with its ticks
back to back (a tick strobe two cycles after the previous ``done``; a START pulse the cycle
before its tick), compares the concatenation of all outputs with the row in each ``done`` cycle
(``!==``: an X is a mismatch) and writes the count and the first mismatches.
"""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import time

from gen.model import OUTPUT_KEYS, IntModel
from gen.progress import Progress
from gen.stimulus import make_stimulus
from sim.rtl.cache import emit_core, keyed_dir, lock

__all__ = ["model_rows", "write_bench", "write_stimulus", "read_result", "run_icarus_soak",
           "FIRST_MISMATCHES"]

#: Mismatching ticks the bench writes out in full.
FIRST_MISMATCHES = 10


def _outputs(manifest, channels):
    """(name, width) of every compared output, in the order of the bench's concatenation."""
    ports = {p["name"]: p for p in manifest["ports"]}
    out = [(f"{k}_{i}", ports[f"{k}_{i}"]["width"]) for i in range(channels) for k in OUTPUT_KEYS]
    return out + [("moving", 1)]


def _fields(manifest, channels, sensor_bits):
    """(name, width) of a row, most significant first."""
    return ([("start", 1)] + [(f"target_{i}", sensor_bits) for i in range(channels)]
            + [(f"sensor_{i}", sensor_bits) for i in range(channels)]
            + _outputs(manifest, channels))


def model_rows(cfg, manifest, mode, seed, ticks):
    """The rows (ints, :func:`_fields` packed) of ``ticks`` model ticks."""
    n = cfg.channels
    fields = _fields(manifest, n, cfg.sensor_bits)
    model = IntModel(cfg)
    stim = make_stimulus(mode, cfg, seed)
    next(stim)
    outputs = None
    rows = []
    for _ in range(ticks):
        sensors, start = stim.send(outputs)
        if start is not None:
            model.request_start(start)
        outputs = model.tick(sensors)
        values = {"start": int(start is not None), "moving": outputs["moving"]}
        for i in range(n):
            values[f"sensor_{i}"] = sensors[i]
            values[f"target_{i}"] = start[i] if start is not None else 0
            for k in OUTPUT_KEYS:
                values[f"{k}_{i}"] = outputs[k][i]
        word = 0
        for name, width in fields:
            word = (word << width) | (values[name] & ((1 << width) - 1))
        rows.append(word)
    return rows


def write_bench(path, manifest, channels, sensor_bits, ticks, stimulus_name="stimulus.hex",
                result_name="result.txt", plusargs=False):
    """The Verilog bench around the bare core ``manifest["top"]``.

    With ``plusargs`` the bench holds up to ``ticks`` rows and runs the number of ticks given
    as ``+ticks=N`` at run time (default ``ticks``), so that one compiled bench (a Verilator
    build of a gate-level netlist takes minutes) serves runs of any length and stimulus.
    """
    fields = _fields(manifest, channels, sensor_bits)
    width = sum(w for _, w in fields)
    lsb, pos = {}, width
    for name, w in fields:
        pos -= w
        lsb[name] = (pos, w)
    out_names = [name for name, _ in _outputs(manifest, channels)]
    out_lsb = lsb[out_names[-1]][0]
    ports = [p for p in manifest["ports"] if p["name"] not in ("clk", "rst")]
    lines = ["`timescale 1ns/1ps", "module soak_tb;", f"  localparam TICKS = {ticks};",
             f"  localparam W = {width};", "  reg [W-1:0] mem [0:TICKS-1];",
             "  reg [W-1:0] row;", "  reg clk = 1'b0;", "  always #10 clk = ~clk;",
             "  reg rst = 1'b1;"]
    for p in ports:
        rng = f" [{p['width'] - 1}:0]" if p["width"] > 1 else ""
        kind = "reg" if p["direction"] == "in" else "wire"
        init = " = 0" if kind == "reg" else ""
        lines.append(f"  {kind}{' signed' if p['signed'] else ''}{rng} {p['name']}{init};")
    conns = ", ".join(f".{p['name']}({p['name']})" for p in manifest["ports"])
    lines.append(f"  {manifest['top']} dut ({conns});")
    got = "{" + ", ".join(out_names) + "}"

    def part(name):
        lo, w = lsb[name]
        return f"row[{lo + w - 1}:{lo}]" if w > 1 else f"row[{lo}]"

    lines += [
        "  integer k, fd, mismatches, n_ticks;",
        "  initial begin",
        "    n_ticks = TICKS;",
        *(['    if (!$value$plusargs("ticks=%d", n_ticks)) n_ticks = TICKS;'] if plusargs else []),
        f'    $readmemh("{stimulus_name}", mem, 0, n_ticks - 1);',
        f'    fd = $fopen("{result_name}", "w");',
        "    mismatches = 0;",
        "    repeat (3) @(negedge clk);",
        "    rst = 1'b0;",
        "    for (k = 0; k < n_ticks; k = k + 1) begin",
        "      row = mem[k];",
        "      @(negedge clk);",
        *[f"      sensor_{i} = {part(f'sensor_{i}')};" for i in range(channels)],
        f"      if ({part('start')}) begin",
        *[f"        target_{i} = {part(f'target_{i}')};" for i in range(channels)],
        "        start = 1'b1;",
        "        @(negedge clk);",
        "        start = 1'b0;",
        "      end",
        "      tick = 1'b1;",
        "      @(negedge clk);",
        "      tick = 1'b0;",
        # done is sampled at falling clock edges, where every output has settled: in a
        # gate-level netlist done may be a LUT output, and a zero-delay glitch inside a time
        # step would wake an @(posedge done) early
        "      @(negedge clk);",
        "      while (done !== 1'b1) @(negedge clk);",
        f"      if ({got} !== row[{out_lsb + sum(w for _, w in _outputs(manifest, channels)) - 1}"
        f":{out_lsb}]) begin",
        "        mismatches = mismatches + 1;",
        f"        if (mismatches <= {FIRST_MISMATCHES})",
        f'          $fdisplay(fd, "mismatch %0d %h", k, {got});',
        "      end",
        "    end",
        # the clock period is 20 (ns): $time / 20 is the cycles simulated
        '    $fdisplay(fd, "ticks %0d mismatches %0d overrun %0d cycles %0d", n_ticks, mismatches,'
        '              overrun, $time / 20);',
        "    $fclose(fd);",
        "    $finish;",
        "  end",
        "endmodule"]
    path = pathlib.Path(path)
    path.write_text("\n".join(lines) + "\n")
    return path


def write_stimulus(path, rows, manifest, cfg):
    """The bench's ``$readmemh`` file: one hex row per tick (:func:`model_rows`)."""
    width = sum(w for _, w in _fields(manifest, cfg.channels, cfg.sensor_bits))
    digits = -(-width // 4)
    pathlib.Path(path).write_text("".join(f"{r:0{digits}x}\n" for r in rows))
    return pathlib.Path(path)


def read_result(text):
    """The bench's result file as ``ticks``, ``mismatches``, ``overrun``, ``cycles`` (clock
    cycles simulated) and ``first_mismatches`` (``(tick, outputs hex)``); ``None`` if it has
    no summary line (the simulation stopped before the end)."""
    lines = [line.split() for line in text.splitlines() if line.strip()]
    summary = [p for p in lines if p[0] == "ticks"]
    if not summary:
        return None
    counts = dict(zip(summary[-1][::2], map(int, summary[-1][1::2])))
    return {**counts, "first_mismatches": [(int(p[1]), p[2]) for p in lines
                                           if p[0] == "mismatch"]}


def run_icarus_soak(cfg, mode, seed, ticks, root, *, corrupt_tick=None):
    """One run: the model's rows, the bench, ``iverilog`` + ``vvp``; returns a summary dict
    (``ticks``, ``mismatches``, ``first_mismatches`` as ``(tick, rtl outputs hex)``, times).

    ``corrupt_tick`` flips one expected bit of that tick (a test of the bench itself).
    """
    bd = keyed_dir(pathlib.Path(root), "icarus_soak", cfg, tick_divider=None, bare=True)
    v, manifest = emit_core(cfg, None, bd, bare=True)
    t0 = time.perf_counter()
    rows = model_rows(cfg, manifest, mode, seed, ticks)
    model_s = time.perf_counter() - t0
    if corrupt_tick is not None:
        rows[corrupt_tick] ^= 1
    run = bd / f"run_{mode}_{seed}_{ticks}{'' if corrupt_tick is None else '_corrupt'}"
    with lock(run):
        write_stimulus(run / "stimulus.hex", rows, manifest, cfg)
        tb = write_bench(run / "soak_tb.v", manifest, cfg.channels, cfg.sensor_bits, ticks)
        subprocess.run(["iverilog", "-g2012", "-o", str(run / "soak.vvp"), "-s", "soak_tb",
                        str(tb), str(v)], check=True, capture_output=True, text=True)
        t1 = time.perf_counter()
        # Icarus says nothing until it is done: a line every 30 s shows it is alive.
        with Progress(f"icarus soak ({mode}, {ticks} ticks)", heartbeat=True, interval_s=30.0,
                      unit="run") as bar:
            res = subprocess.run(["vvp", "-n", "soak.vvp"], cwd=run, capture_output=True,
                                 text=True)
            bar.update()
        sim_s = time.perf_counter() - t1
        text = (run / "result.txt").read_text() if (run / "result.txt").exists() else ""
    counts = read_result(text)
    if res.returncode != 0 or counts is None:
        raise RuntimeError(f"vvp failed (code {res.returncode}): {res.stdout[-2000:]}"
                           f"{res.stderr[-2000:]}")
    out = {"simulator": "icarus", "form": "bare core, ticks back to back", "mode": mode,
           "seed": seed, **counts, "model_s": model_s,
           "icarus_s": sim_s, "ticks_per_s": ticks / sim_s,
           "latency_cycles": manifest["latency_cycles"],
           "load_average_1_5_15": list(os.getloadavg())}
    (run / "summary.json").write_text(json.dumps(out, indent=1))
    return out
