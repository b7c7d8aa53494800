"""The host side of the board (pure Python): the frame codec (:mod:`~boards.host.protocol`,
a public module read qualified, ``protocol.encode_frame``) and the host tool
(:mod:`~boards.host.tool`: a :class:`Board` on a :class:`Link`, the experiments it runs).

The door is lazy (:func:`gen.door.attach`): the tool is also a program (``python -m
boards.host.tool``), which ``runpy`` must find not yet imported by its package, and the codec's
users do not load the tool (which imports the board's gateware for its IDENT).
"""

from gen import door

__getattr__, __dir__, __all__ = door.attach(__name__, submodules=["protocol"], attrs={
    "tool": ["Board", "BoardRefused", "DesignMismatch", "Link", "LinkError", "SerialLink",
             "check_design", "load_gains", "run_experiment", "run_trials"],
})
