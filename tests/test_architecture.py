"""The import graph of the product code: arrows only point down, and there is no cycle.

Every module under ``gen/``, ``hdl/``, ``boards/`` and ``sim/`` is parsed (stdlib :mod:`ast`,
nothing is imported) and each first-party import, at module level or inside a function, is an
arrow from the importing module to the imported one. The test fails on

1. a cycle;
2. an upward arrow: the layers are ``gen < hdl < boards < sim.plant = sim.rtl < sim.loop =
   sim.runs = sim.cosim_tb < sim.experiments = sim.cosim = sim.bench`` (:data:`LAYERS`); a module
   no entry places fails too, so a new top-level module of ``sim/`` must be given its layer;
3. a product module importing ``tests``;
4. an import of a first-party module inside a function with no comment saying why on its line
   or directly above its group of imports (an optional dependency, a build-time tool, a cheap
   import for the module's other users), unless :data:`ALLOWED_LOCAL_IMPORTS` lists it with the
   reason;
5. product code outside a room of :data:`DOORS` importing a module inside it instead of the
   room's door (its ``__init__``, which lists the public names in ``__all__``); tests may reach
   inside, as white-box tests do. A door may name a module of its room as a public name (a
   namespace read qualified, like ``amaranth.lib.wiring``): ``from hdl.io import link_format``
   goes through the door, ``from hdl.io.link_format import Command`` does not. A lazy door
   (:func:`gen.door.attach`) is read from its two literals: its names, and an arrow to each
   module it names.

Each failure prints the offending edge (importer -> imported, file:line).
"""

import ast
import dataclasses
import pathlib

import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("gen", "hdl", "boards", "sim")

#: Layer of each room, lowest first: a module may import its own layer or a lower one. A key
#: places the module of that name and, when it is a package, everything inside it.
LAYERS = {
    "gen": 0,
    "hdl": 1,
    "boards": 2,
    "sim": 3,              # the package itself (its __init__ imports nothing above the plant)
    "sim.plant": 3,
    "sim.rtl": 3,
    "sim.loop": 4,
    "sim.runs": 4,
    "sim.board_sim": 4,
    "sim.cosim_tb": 4,
    "sim.experiments": 5,
    "sim.cosim": 5,
    "sim.bench": 5,
    "sim.faults": 5,
    "sim.digests": 5,
    "sim.gls": 4,
    "sim.native": 4,
}
#: Keys of LAYERS that are packages whose submodules inherit the layer (the rest are modules,
#: or packages listed for themselves only).
ROOMS = ("gen", "hdl", "boards", "sim.plant", "sim.rtl", "sim.experiments", "sim.gls",
         "sim.native", "sim.board_sim")

#: Rooms entered only through their door, the package's ``__init__`` (which declares the room's
#: public names in ``__all__``, or through :func:`gen.door.attach`).
DOORS = ("gen.schedule", "hdl.core", "hdl.io", "boards.host", "sim.rtl",
         "sim.experiments", "sim.plant", "sim.gls", "sim.board_sim", "sim.native")

#: ``(importer, imported): reason`` for imports inside functions that carry no comment.
ALLOWED_LOCAL_IMPORTS: dict[tuple[str, str], str] = {}


@dataclasses.dataclass(frozen=True)
class Edge:
    """One first-party import: ``src`` imports ``dst`` at ``path:line``."""
    src: str
    dst: str
    path: str = "?"
    line: int = 0
    local: bool = False        # inside a function
    explained: bool = True     # a comment on its line or directly above its group of imports
    through: str = ""          # the package of ``from package import module``

    def __str__(self):
        where = "function-level " if self.local else ""
        return f"{self.src} -> {self.dst} ({where}import at {self.path}:{self.line})"


def module_name(path: pathlib.Path, root: pathlib.Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def discover(root: pathlib.Path = REPO) -> dict[str, pathlib.Path]:
    """``{module name: path}`` of every product module."""
    return {module_name(p, root): p for pkg in PACKAGES for p in sorted((root / pkg).rglob("*.py"))}


def _explained(lines: list[str], lineno: int) -> bool:
    """A comment on the import's line, or directly above the run of imports it belongs to."""
    def is_comment(text):
        body = text.split("#", 1)[1].strip() if "#" in text else ""
        return bool(body) and not body.startswith(("noqa", "type:"))
    if is_comment(lines[lineno - 1]):
        return True
    k = lineno - 2
    while k >= 0 and lines[k].strip().startswith(("import ", "from ")):
        k -= 1
    return k >= 0 and lines[k].strip().startswith("#") and is_comment(lines[k])


def _resolve(name: str, modules) -> str:
    """The longest prefix of ``name`` that is a known module (``a.b.c`` may be a function)."""
    parts = name.split(".")
    for n in range(len(parts), 0, -1):
        candidate = ".".join(parts[:n])
        if candidate in modules:
            return candidate
    return name


def _attach_call(tree):
    """The keyword literals of a lazy door's ``door.attach(__name__, ...)`` call, or None."""
    for node in tree.body:
        call = getattr(node, "value", None)
        if (isinstance(node, ast.Assign) and isinstance(call, ast.Call)
                and ast.unparse(call.func) in ("door.attach", "attach")):
            return {k.arg: ast.literal_eval(k.value) for k in call.keywords}
    return None


def door_names(path: pathlib.Path):
    """The public names a door declares: its literal ``__all__`` plus a lazy door's names."""
    tree = ast.parse(path.read_text())
    names = []
    for node in tree.body:
        targets = node.targets if isinstance(node, ast.Assign) else []
        if any(getattr(t, "id", None) == "__all__" for t in targets):
            # the literal names (a ``*names`` of a lazy door's list is read below)
            names += [n.value for n in ast.walk(node.value)
                      if isinstance(n, ast.Constant) and isinstance(n.value, str)]
    lazy = _attach_call(tree)
    if lazy:
        names += list(lazy.get("submodules", ())) + [
            n for group in lazy.get("attrs", {}).values() for n in group]
    return names


def imports_of(module: str, path: pathlib.Path, modules, root: pathlib.Path = REPO):
    """The first-party (and ``tests``) imports of one module, as :class:`Edge` objects."""
    src = path.read_text()
    lines = src.splitlines()
    tree = ast.parse(src, filename=str(path))
    rel = path.relative_to(root).as_posix()
    edges = []
    lazy = _attach_call(tree) if path.name == "__init__.py" else None
    if lazy:      # a lazy door imports each module it names (on first use)
        for sub in sorted(set(lazy.get("submodules", ())) | set(lazy.get("attrs", {}))):
            edges.append(Edge(module, _resolve(f"{module}.{sub}", modules), rel, 0))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    local_nodes = {id(n) for fn in ast.walk(tree)
                   if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
                   for n in ast.walk(fn) if isinstance(n, (ast.Import, ast.ImportFrom))}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                prefix = ".".join(base + ([node.module] if node.module else []))
            else:
                prefix = node.module
            targets = [f"{prefix}.{a.name}" for a in node.names]
        else:
            continue
        for target in targets:
            if target.split(".")[0] not in PACKAGES + ("tests",):
                continue
            dst = _resolve(target, modules)
            if dst == module:
                continue
            local = id(node) in local_nodes
            through = (prefix if isinstance(node, ast.ImportFrom) and dst != prefix
                       and dst.startswith(f"{prefix}.") else "")
            edges.append(Edge(module, dst, rel, node.lineno, local,
                              not local or _explained(lines, node.lineno), through))
    return edges


def layer_of(module: str):
    """The layer :data:`LAYERS` gives ``module``, or None when no entry places it."""
    if module in LAYERS:
        return LAYERS[module]
    for room in sorted(ROOMS, key=len, reverse=True):
        if module.startswith(room + "."):
            return LAYERS[room]
    return None


def find_cycles(modules, edges) -> list[list[str]]:
    """One cycle (as a closed path of module names) per strongly connected component."""
    graph = {m: sorted({e.dst for e in edges if e.src == m and e.dst in modules}) for m in modules}
    index, low, on_stack, stack, sccs = {}, {}, set(), [], []

    def strongconnect(v):          # Tarjan; the graph is a few hundred nodes, recursion is fine
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                strongconnect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            scc = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                scc.append(w)
                if w == v:
                    break
            if len(scc) > 1 or v in graph[v]:
                sccs.append(set(scc))

    for v in sorted(graph):
        if v not in index:
            strongconnect(v)
    cycles = []
    for scc in sccs:
        start = min(scc)
        # breadth-first from start back to start inside the component: a shortest cycle
        paths = {start: [start]}
        frontier = [start]
        found = None
        while frontier and found is None:
            nxt = []
            for v in frontier:
                for w in graph[v]:
                    if w == start:
                        found = paths[v] + [start]
                        break
                    if w in scc and w not in paths:
                        paths[w] = paths[v] + [w]
                        nxt.append(w)
                if found:
                    break
            frontier = nxt
        cycles.append(found)
    return cycles


def _inside(module: str, room: str) -> bool:
    return module == room or module.startswith(room + ".")


def problems(modules, edges, layer=layer_of, doors=DOORS) -> list[str]:
    """Every rule the graph breaks, one line each, naming the offending edge."""
    out = []
    public = {room: set(door_names(modules[room])) for room in doors if room in modules}
    for e in edges:
        for room in doors:
            named = e.through == room and e.dst.rpartition(".")[2] in public.get(room, ())
            if (e.dst.startswith(room + ".") and not _inside(e.src, room)
                    and not e.src.startswith("tests") and not named):
                out.append(f"import around the door of {room}: {e}")
    for m in sorted(modules):
        if not m.startswith("tests") and layer(m) is None:
            out.append(f"unplaced module: {m} (give it a layer in LAYERS)")
    for cycle in find_cycles(modules, edges):
        out.append("import cycle: " + " -> ".join(cycle))
    for e in edges:
        if e.dst.split(".")[0] == "tests":
            out.append(f"product code imports tests: {e}")
            continue
        lo, hi = layer(e.src), layer(e.dst)
        if lo is not None and hi is not None and hi > lo:
            out.append(f"upward import (layer {lo} -> {hi}): {e}")
        if e.local and not e.explained and (e.src, e.dst) not in ALLOWED_LOCAL_IMPORTS:
            out.append(f"function-level import without a comment saying why: {e}")
    return out


@pytest.fixture(scope="module")
def graph():
    modules = discover()
    edges = [e for m, p in modules.items() for e in imports_of(m, p, modules)]
    return modules, edges


def test_every_module_is_parsed(graph):
    modules, edges = graph
    # the walk really covers the tree: each package and the modules other tests exercise
    for name in ("gen.model", "hdl.core", "boards.de0_nano", "sim.plant.plant", "sim.rtl.cache",
                 "sim.runs", "sim.experiments.runner", "sim.cosim"):
        assert name in modules, name
    assert any(e.src.startswith("hdl.core.") and e.dst.startswith("gen.") for e in edges)


def test_import_graph_points_down_without_cycles(graph):
    modules, edges = graph
    found = problems(modules, edges)
    assert not found, "\n" + "\n".join(found)


def _defined_names(path: pathlib.Path) -> set[str]:
    """The names a module binds at its top level (definitions, assignments, imports)."""
    names = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            for target in node.targets if isinstance(node, ast.Assign) else [node.target]:
                names |= {n.id for n in ast.walk(target) if isinstance(n, ast.Name)}
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names |= {(a.asname or a.name).split(".")[0] for a in node.names}
    return names


def test_every_door_declares_its_public_names():
    for room in DOORS:
        init = REPO / room.replace(".", "/") / "__init__.py"
        assert door_names(init), f"{room}: its __init__ declares no __all__"
        lazy = _attach_call(ast.parse(init.read_text()))
        if not lazy:
            continue
        # each name of a lazy door lives where the door says (else the first use fails)
        for sub, names in lazy.get("attrs", {}).items():
            home = REPO / room.replace(".", "/") / f"{sub}.py"
            missing = set(names) - _defined_names(home)
            assert not missing, f"{room}: {sorted(missing)} not defined in {home.name}"
        for sub in lazy.get("submodules", ()):
            assert (REPO / room.replace(".", "/") / f"{sub}.py").exists(), f"{room}.{sub}"


def test_every_room_has_a_door():
    """Every sub-package of the product code is a room of :data:`DOORS` (a new one gets its
    door, and the checker then holds outsiders to it)."""
    rooms = {module_name(p, REPO) for pkg in PACKAGES for p in (REPO / pkg).rglob("__init__.py")}
    assert rooms - set(PACKAGES) == set(DOORS), sorted((rooms - set(PACKAGES)) ^ set(DOORS))


def _is_program(path: pathlib.Path) -> bool:
    tree = ast.parse(path.read_text())
    return any(isinstance(n, ast.If) and "__main__" in ast.unparse(n.test) for n in tree.body)


def test_no_door_imports_a_program_of_its_room(graph):
    """``python -m room.module`` imports the room's door first: a door that imported the
    program's module already would make runpy run a second copy of it (a RuntimeWarning), so
    such a module's names go through a lazy door (:func:`gen.door.attach`) or stay out."""
    modules, edges = graph
    eager = {e.dst: e for e in edges if e.src in DOORS and e.line and _inside(e.dst, e.src)}
    found = [str(e) for dst, e in eager.items() if dst in modules and _is_program(modules[dst])]
    assert not found, "\n" + "\n".join(found)


def test_checker_reports_an_import_around_a_door(tmp_path):
    """A fake tree with a room whose door is bypassed: the checker names that import only."""
    files = {
        "gen/__init__.py": "",
        "gen/room/__init__.py": "from .inner import y\n\n__all__ = [\"y\"]\n",
        "gen/room/inner.py": "y = 1\n",
        "gen/room/other.py": "from gen.room.inner import y\n",      # inside: fine
        "gen/user.py": "from gen.room import y\n",                  # through the door: fine
        "gen/sneak.py": "from gen.room.inner import y\n",           # around the door
        "hdl/__init__.py": "",
        "hdl/sneak.py": "import gen.room.inner\n",                  # around the door
        # a lazy door naming a module of its room (``wire``) and a name of another (``z``)
        "gen/lazy/__init__.py": ("from gen import door\n\n__getattr__, __dir__, __all__ = "
                                 "door.attach(__name__, submodules=[\"wire\"], "
                                 "attrs={\"inner\": [\"z\"]})\n"),
        "gen/lazy/inner.py": "z = 1\n",
        "gen/lazy/wire.py": "w = 1\n",
        "gen/lazy/hidden.py": "h = 1\n",
        "gen/named.py": "from gen.lazy import wire, z\n",          # through the door: fine
        "gen/hidden.py": "from gen.lazy import hidden\n",          # a module the door hides
        "gen/qualified.py": "from gen.lazy.wire import w\n",       # around the door
    }
    for rel, text in files.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    modules = {module_name(p, tmp_path): p for p in sorted(tmp_path.rglob("*.py"))}
    edges = [e for m, p in modules.items() for e in imports_of(m, p, modules, tmp_path)]
    found = problems(modules, edges, doors=("gen.room", "gen.lazy"))
    report = "\n".join(found)
    assert sorted(f.split(" (")[0] for f in found) == [
        "import around the door of gen.lazy: gen.hidden -> gen.lazy.hidden",
        "import around the door of gen.lazy: gen.qualified -> gen.lazy.wire",
        "import around the door of gen.room: gen.sneak -> gen.room.inner",
        "import around the door of gen.room: hdl.sneak -> gen.room.inner"], report
    # the lazy door's arrows are the modules it names
    assert {e.dst for e in edges if e.src == "gen.lazy" and e.dst.startswith("gen.lazy.")} == {
        "gen.lazy.inner", "gen.lazy.wire"}


def test_allow_list_entries_are_still_needed(graph):
    """An allow-listed import that was removed or commented must leave the list."""
    _, edges = graph
    needed = {(e.src, e.dst) for e in edges if e.local and not e.explained}
    assert set(ALLOWED_LOCAL_IMPORTS) <= needed, set(ALLOWED_LOCAL_IMPORTS) - needed


def test_checker_reports_cycles_upward_arrows_and_the_rest(tmp_path):
    """A tiny fake tree with each fault: the checker names every one (so the real test can fail)."""
    files = {
        "gen/__init__.py": "",
        "gen/a.py": "from gen import b\n",
        "gen/b.py": "import gen.a\n",                          # cycle gen.a <-> gen.b
        "gen/c.py": "from hdl.core import X\n",                 # upward: gen -> hdl
        "hdl/__init__.py": "",
        "hdl/core.py": "X = 1\n\ndef f():\n    from gen import a\n    return a\n",  # no why
        "hdl/ok.py": "def f():\n    # why: optional dependency\n    from gen import c\n",
        "sim/__init__.py": "",
        "sim/mystery.py": "from tests.helpers import h\n",      # unplaced; imports tests
    }
    for rel, text in files.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    modules = {module_name(p, tmp_path): p for p in sorted(tmp_path.rglob("*.py"))}
    edges = [e for m, p in modules.items() for e in imports_of(m, p, modules, tmp_path)]
    found = problems(modules, edges)
    report = "\n".join(found)
    assert "import cycle: gen.a -> gen.b -> gen.a" in found, report
    assert any(f.startswith("upward import (layer 0 -> 1): gen.c -> hdl.core") for f in found)
    assert any(f.startswith("function-level import without a comment saying why: "
                            "hdl.core -> gen.a") for f in found), report
    assert "unplaced module: sim.mystery (give it a layer in LAYERS)" in found, report
    assert any(f.startswith("product code imports tests: sim.mystery -> tests.helpers")
               for f in found), report
    assert not any("hdl.ok" in f for f in found), report     # explained, and downward
    assert len(found) == 5, report
