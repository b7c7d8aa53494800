"""Running the RTL: the one build cache (:mod:`~sim.rtl.cache`), the cocotb runner and the
toolchain set-up (:mod:`~sim.rtl.hdlsim`), the native Verilator harnesses of the core
(:mod:`~sim.rtl.harness`) and of the whole board (:mod:`~sim.rtl.board_harness`), the clock
wrapper, the Icarus soak bench, the link fuzzer and the GTKWave save files (:mod:`~sim.rtl.waves`).

The door is lazy (:func:`gen.door.attach`): two of its modules are programs (``python -m
sim.rtl.harness``, ``python -m sim.rtl.link_fuzz``), which ``runpy`` must find not yet imported
by their package, and a user of the wave files or the cache does not load the harnesses.
"""

from gen import door

__getattr__, __dir__, __all__ = door.attach(__name__, attrs={
    "board_harness": ["VerilatorBoard", "build_board_harness", "wave_groups"],
    "cache": ["REPO", "emit_core", "keyed_dir", "lock", "prepare_rtl"],
    "harness": ["VerilatorCore", "VerilatorCores", "build_harness"],
    "hdlsim": ["SIMULATORS", "WAIVERS", "run_cocotb", "setup_toolchain", "tb_args"],
    "icarus_soak": ["model_rows", "read_result", "run_bench", "run_icarus_soak", "write_bench",
                    "write_stimulus"],
    "link_fuzz": ["fuzz"],
    "waves": ["CORE_HARNESS_SCOPE", "core_groups", "write_gtkw"],
    "wrapper": ["write_clock_wrapper"],
})
