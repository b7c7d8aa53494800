"""A room's door whose public names are imported on first use (PEP 562).

A room (sub-package) declares its public names in its ``__init__``; product code outside the
room imports only those (``tests/test_architecture.py`` enforces it). Most doors import their
modules when the package is imported. A room with a program inside it (``python -m
sim.rtl.link_fuzz``) cannot: ``runpy`` imports the package first, and a door that had already
imported the program's module makes it run a second copy of that module as ``__main__`` (with a
``RuntimeWarning``). A room whose modules pull heavy libraries (Dask, the gateware) should not
load them all for a user of one light name either. Such a door is written as::

    __getattr__, __dir__, __all__ = door.attach(__name__, submodules=["metrics"], attrs={
        "runner": ["run_experiments", "RTL_BUILD_ROOT"],
        "specs": ["table4_specs", "table5_specs"],
    })

which is the form of the Scientific Python ecosystem's SPEC 1 (``lazy_loader.attach``), without
the dependency. ``from sim.experiments import run_experiments`` then imports
``sim.experiments.runner`` and returns its ``run_experiments``; ``from sim.experiments import
metrics`` returns the module (a namespace its users read qualified, as ``amaranth.lib.wiring``).
The architecture test reads the two literals to know the door's names and its arrows.
"""

import importlib

__all__ = ["attach"]


def attach(package, submodules=(), attrs=None):
    """The ``__getattr__``, ``__dir__`` and ``__all__`` of a lazy door.

    Parameters
    ----------
    package : str
        The room's package name (the door's ``__name__``).
    submodules : sequence of str
        Modules of the room that are public names themselves.
    attrs : dict of str to list of str
        ``{module: [name, ...]}``: each public name and the module of the room it lives in.

    Returns
    -------
    (callable, callable, list of str)
        The module-level ``__getattr__`` and ``__dir__`` of the door, and its ``__all__``.

    Raises
    ------
    ValueError
        A public name given twice, or a name in ``attrs`` that is also one of the room's
        ``submodules`` or of the modules ``attrs`` names (importing that module would set the
        package attribute of the same name to the module, shadowing the name).
    """
    attrs = attrs or {}
    home = {}
    for module, names in attrs.items():
        for name in names:
            if name in home or name in submodules or name in attrs:
                raise ValueError(f"{package}: public name {name!r} given twice or shadowed by a "
                                 f"module of the same name")
            home[name] = module
    public = list(submodules) + list(home)

    def __getattr__(name):
        if name in submodules:
            return importlib.import_module(f"{package}.{name}")
        if name not in home:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{home[name]}"), name)
        setattr(importlib.import_module(package), name, value)   # later look-ups skip this
        return value

    def __dir__():
        return sorted(set(public) | set(vars(importlib.import_module(package))))

    return __getattr__, __dir__, public
