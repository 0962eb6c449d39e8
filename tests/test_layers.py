"""The library's layers (``hms.LAYERS``): no import circle, no import from a layer above.

The imports are parsed from the source (inside functions too, where the heavy ones live), so
the test needs no import of the modules. The checks run on the real tree and on made-up trees
that break each rule, so that each is seen to fail.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import hms

HMS = Path(hms.__file__).parent


def module_imports(root: Path) -> dict[str, set[str]]:
    """Every module under ``root`` (a package named ``hms``) -> the ``hms`` modules it imports."""
    modules = {}
    for path in root.rglob("*.py"):
        parts = ("hms",) + path.relative_to(root).with_suffix("").parts
        modules[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        deps = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module and node.module.split(".")[0] == "hms":
                for alias in node.names:  # `from hms.core import names` imports the module hms.core.names
                    full = f"{node.module}.{alias.name}"
                    deps.add(full if full in modules else node.module)
            elif isinstance(node, ast.ImportFrom) and node.level:
                raise AssertionError(f"{path}: relative import; write the module's full name")
            elif isinstance(node, ast.Import):
                deps |= {a.name for a in node.names if a.name.split(".")[0] == "hms"}
        graph[name] = deps - {name}
    return graph


def layer_of(module: str, layers) -> int | None:
    if module == "hms":
        return -1  # the root package (its __version__) is below everything
    for i, (_, members) in enumerate(layers):
        if any(module == m or module.startswith(m + ".") for m in members):
            return i
    return None


def layer_problems(graph: dict[str, set[str]], layers) -> list[str]:
    problems = []
    for module, deps in sorted(graph.items()):
        here = layer_of(module, layers)
        if here is None:
            problems.append(f"{module} is in no layer of hms.LAYERS: add it to one")
            continue
        for dep in sorted(deps):
            there = layer_of(dep, layers)
            if there is not None and there > here:
                problems.append(f"{module} ({layers[here][0]}) imports {dep} from the layer above it "
                                f"({layers[there][0]})")
    return problems


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import circles: strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in graph:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_library_has_no_circle_and_no_upward_import():
    graph = module_imports(HMS)
    assert len(graph) > 60  # the whole tree was read
    assert circles(graph) == []
    assert layer_problems(graph, hms.LAYERS) == []


def test_no_flat_stage_module_beside_the_subpackages():
    """Only the layer list's own top-level modules stay flat; every stage is a subpackage with a ``stage.py``."""
    flat = {f"hms.{p.stem}" for p in HMS.glob("*.py")} - {"hms.__init__"}
    assert flat == {"hms.profiles", "hms.contents"}  # the top layer's whole-run modules, nothing else
    for stage in ("objects", "layout", "physics", "vision", "dataset", "learning", "search", "tables"):
        assert (HMS / stage / "stage.py").exists(), stage


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    root = tmp_path / "hms"
    for rel, text in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)
    return root


def test_an_upward_import_is_found(tmp_path):
    root = _tree(tmp_path, {"__init__.py": "", "core/__init__.py": "", "core/io.py": "",
                            "world/__init__.py": "", "world/scene_graph.py": "from hms.core.io import x\n",
                            "core/paths.py": "def f():\n    from hms.world.scene_graph import House\n"})
    problems = layer_problems(module_imports(root), hms.LAYERS)
    assert problems == ["hms.core.paths (core) imports hms.world.scene_graph from the layer above it (world)"]


def test_a_circle_is_found(tmp_path):
    root = _tree(tmp_path, {"__init__.py": "", "vision/__init__.py": "",
                            "vision/observe.py": "from hms.vision.stage import renderer\n",
                            "vision/stage.py": "from hms.vision import layers\n",
                            "vision/layers.py": "def f():\n    from hms.vision.observe import ShelfView\n"})
    graph = module_imports(root)
    assert layer_problems(graph, hms.LAYERS) == []  # one layer: only the circle is wrong
    assert circles(graph) == [["hms.vision.layers", "hms.vision.observe", "hms.vision.stage"]]


def test_a_module_outside_the_layers_is_named(tmp_path):
    root = _tree(tmp_path, {"__init__.py": "", "verify.py": "from hms.core.io import x\n"})
    assert layer_problems(module_imports(root), hms.LAYERS) == ["hms.verify is in no layer of hms.LAYERS: add it to one"]


def test_a_relative_import_is_refused(tmp_path):
    root = _tree(tmp_path, {"__init__.py": "", "core/__init__.py": "", "core/io.py": "from . import paths\n"})
    with pytest.raises(AssertionError, match="relative import"):
        module_imports(root)
