"""Run a design in Amaranth's simulator on the board clock (the I/O blocks' tests share it)."""

from amaranth.sim import Simulator

#: The DE0-Nano's clock, at which the I/O blocks' tests run them.
CLK_HZ = 50e6


def run(dut, *testbenches, processes=(), deadline_cycles=None):
    """Simulate ``dut`` at :data:`CLK_HZ` with ``testbenches`` and ``processes``.

    Runs until the testbenches return, or for ``deadline_cycles`` clock cycles when given.
    """
    sim = Simulator(dut)
    sim.add_clock(1 / CLK_HZ)
    for p in processes:
        sim.add_process(p)
    for tb in testbenches:
        sim.add_testbench(tb)
    if deadline_cycles is None:
        sim.run()
    else:
        sim.run_until(deadline_cycles / CLK_HZ)
