"""Gate-level simulation (``make gls``): the synthesised and routed netlists of the core
against the integer model, with mutants that must be caught, and the board's netlist in the
closed loop against the RTL board (:mod:`sim.gls.board`; the program: :mod:`sim.gls.cli`)."""

from sim.gls.board import run_board
from sim.gls.mutants import MUTANTS, Mutant, apply_mutant
from sim.gls.netlist import TARGETS, Target, build_netlist
from sim.gls.run import simulate

__all__ = ["MUTANTS", "Mutant", "apply_mutant", "TARGETS", "Target", "build_netlist",
           "simulate", "run_board"]
