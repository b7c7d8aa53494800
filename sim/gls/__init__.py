"""Gate-level simulation (``make gls``): the synthesised and routed netlists of the core
against the integer model, with mutants that must be caught (:mod:`sim.gls.cli`)."""

from sim.gls.mutants import MUTANTS, Mutant, apply_mutant
from sim.gls.netlist import TARGETS, Target, build_netlist
from sim.gls.run import simulate

__all__ = ["MUTANTS", "Mutant", "apply_mutant", "TARGETS", "Target", "build_netlist",
           "simulate"]
