"""Parameter validation in a component's ``__init__`` without Amaranth's "unused" warning.

The checks themselves are :mod:`gen.checks` (one validator for configuration, gateware and
plant); this module holds the one piece that is Amaranth's business: a component whose
``__init__`` rejected its parameters was never meant to be elaborated, so the warning Amaranth
gives at garbage collection for a component "created but never used" would only bury the real
error. Amaranth has no public switch for that; its ``MustUse`` mix-in reads the private
``_MustUse__silence`` attribute, set here and nowhere else.
"""

import contextlib

__all__ = ["validating", "silence_unused", "check_only"]


def silence_unused(*components):
    """Tell Amaranth that ``components`` will never be elaborated (no "unused" warning)."""
    for component in components:
        component._MustUse__silence = True


@contextlib.contextmanager
def validating(component, built=()):
    """Run ``component``'s parameter checks; on any error silence it and re-raise.

    Parameters
    ----------
    component : wiring.Component
        The component being constructed (``self``).
    built : list, optional
        Sub-components constructed inside the block; read when the error happens, so the list
        may grow inside the block. They are silenced as well: a later check rejected the
        whole component, so they will never be elaborated either.
    """
    try:
        yield
    except Exception:
        silence_unused(component, *built)
        raise


def check_only(cls, *args, **kwargs):
    """Construct ``cls(*args, **kwargs)`` for its parameter checks alone, then silence it and
    every component it holds (it is never elaborated); the checks' errors propagate.

    A command line uses this to refuse bad options before it builds anything."""
    seen = set()

    def silence(obj):
        if id(obj) in seen:
            return
        seen.add(id(obj))
        if isinstance(obj, (list, tuple, set)):
            items = obj
        elif isinstance(obj, dict):
            items = obj.values()
        elif hasattr(obj, "_MustUse__silence") or hasattr(type(obj), "elaborate"):
            silence_unused(obj)
            items = vars(obj).values() if hasattr(obj, "__dict__") else ()
        else:
            return
        for item in items:
            silence(item)

    silence(cls(*args, **kwargs))
