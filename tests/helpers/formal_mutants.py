"""What a deliberately broken design must do to a formal property: fail it by a trace.

A mutant counts as caught only by a counterexample from the initial state (status FAIL with a
trace): an UNKNOWN (an induction step that did not close) may be a path through unreachable
states, and says nothing about the mutant.
"""

from hdl import formal

__all__ = ["run_like", "assert_counterexample"]


def run_like(check_name, spec, tmp_path, *, depth=None, mode=None, name=None):
    """Run ``spec`` (a mutant's spec, built as the registry entry ``check_name`` builds its
    own, its ``sby_script`` untouched) in the entry's mode and depth, or in ``mode``/``depth``
    when the entry's depth is too short for a trace from reset (a k-induction's base case is a
    bounded check of its depth: ``mode="bmc"`` with a deeper ``depth`` runs that base case
    further)."""
    check = {c.name: c for c in formal.CHECKS}[check_name]
    return formal.run(spec, name=name or f"mutant_{check_name}", mode=mode or check.mode,
                      depth=depth or check.depth, work_dir=tmp_path)


def assert_counterexample(result, caught, allowed=()):
    """``result`` is a FAIL with a counterexample trace, its failed properties include every
    message of ``caught`` and nothing outside ``caught`` and ``allowed``."""
    assert result.status == "FAIL", f"{result.status}: {result.detail} (log {result.log_path})"
    log = result.log_path.read_text()
    # a bounded check's trace, or a k-induction's base case's (not only its induction step's)
    assert ("summary: counterexample trace:" in log
            or "summary: counterexample trace [basecase]:" in log), result.detail
    failed = set(result.failed)
    assert set(caught) <= failed, result.failed
    assert failed <= set(caught) | set(allowed), result.failed
