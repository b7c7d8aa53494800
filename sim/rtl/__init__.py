"""Running the RTL: the build cache, the cocotb runner and the native Verilator harness."""
