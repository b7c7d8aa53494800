"""The native closed loop: the verilated core and the plant stepped per tick in one native call
per block of ticks, bit-identical to :func:`sim.loop.run_loop` (:mod:`sim.native.closed_loop`)."""

from sim.native.closed_loop import (
    NativeUnavailable,
    core_only_native,
    fallback_note,
    native_batch_supported,
    native_loop_supported,
    run_native_batch_loop,
    run_native_loop,
)

__all__ = ["NativeUnavailable", "run_native_loop", "native_loop_supported", "core_only_native",
           "run_native_batch_loop", "native_batch_supported", "fallback_note"]
