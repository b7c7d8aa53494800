"""The native closed loop: the verilated core and the plant stepped per tick in one native call
per block of ticks, bit-identical to :func:`sim.loop.run_loop` (:mod:`sim.native.closed_loop`)."""

from sim.native.closed_loop import (
    NativeUnavailable,
    core_replay_native,
    fallback_note,
    loop_ctrls,
    native_batch_supported,
    native_loop_supported,
    physics_replay_native,
    run_native_batch_loop,
    run_native_loop,
)

__all__ = ["NativeUnavailable", "run_native_loop", "native_loop_supported", "run_native_batch_loop",
           "native_batch_supported", "fallback_note", "loop_ctrls", "physics_replay_native",
           "core_replay_native"]
