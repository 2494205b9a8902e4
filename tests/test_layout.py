"""The shape of the code: imports that point one way, no circles, no borrowed private names,
lists kept in two places that agree, the old module names, a light ``slam --help``, small modules.

Everything here reads the source with :mod:`ast`; nothing heavy is imported except in (d) and (e).
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("slam", "landmarks", "geometry")
MAX_MODULE_LINES = 560


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    """Every module of the three packages, by dotted name."""
    found = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            if "__pycache__" not in path.parts:
                found[_module_name(path)] = path
    return found


MODULES = _modules()


def _is_project(name: str) -> bool:
    return name.split(".")[0] in PACKAGES


def _absolute(node: ast.ImportFrom, module: str, path: Path) -> str:
    """The module an ``ImportFrom`` names, relative imports resolved against ``module``."""
    if not node.level:
        return node.module or ""
    package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    base = package[: len(package) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(module: str) -> list[tuple[str, str | None, int]]:
    """(imported module, name taken from it or None, line) of every import of a project module,
    at the top level, inside functions and under ``if TYPE_CHECKING`` alike."""
    path = MODULES[module]
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(a.name, None, node.lineno) for a in node.names if _is_project(a.name)]
        elif isinstance(node, ast.ImportFrom):
            source = _absolute(node, module, path)
            if _is_project(source):
                found += [(source, a.name, node.lineno) for a in node.names]
    return found


def _dependencies(module: str) -> dict[str, int]:
    """The project modules ``module`` imports explicitly (``from pkg import submodule`` counts as
    the submodule), with the line of the first such import."""
    deps: dict[str, int] = {}
    for source, name, line in _imports(module):
        target = f"{source}.{name}" if name is not None and f"{source}.{name}" in MODULES else source
        if target in MODULES and target != module:
            deps.setdefault(target, line)
    return deps


def _strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components (iterative), those of two or more modules."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    components = []
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    components.append(sorted(component))
    return components


def test_the_scan_sees_the_packages_and_their_imports():
    # the checks below are only as good as the scan: it must find the modules and the edges
    assert {"slam.pipeline", "slam.frontend.tracker", "slam.loops.closing", "slam.cli", "landmarks",
            "geometry.se3"} <= set(MODULES)  # fmt: skip
    assert "slam.loops.detection" in _dependencies("slam.loops.closing")
    assert "slam.frontend" in _dependencies("slam.pipeline")
    # an import inside a function counts: slam.cli.inspect imports slam.map.store in cmd_inspect
    assert "slam.map.store" in _dependencies("slam.cli.inspect")
    assert _strongly_connected({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _strongly_connected({"a": {"b"}, "b": set()}) == []


def test_no_import_circle_between_modules():
    graph = {m: set(_dependencies(m)) for m in MODULES}
    circles = _strongly_connected(graph)
    described = []
    for circle in circles:
        members = set(circle)
        edges = [f"{m} -> {d} (line {line})" for m in circle for d, line in _dependencies(m).items()
                 if d in members]  # fmt: skip
        described.append("; ".join(edges))
    assert not circles, "import circles:\n" + "\n".join(described)


def test_no_module_imports_another_modules_private_name():
    borrowed = []
    for module in MODULES:
        for source, name, line in _imports(module):
            if name is None or not name.startswith("_") or (name.startswith("__") and name.endswith("__")):
                continue
            if source in MODULES and source != module:
                borrowed.append(f"{MODULES[module].relative_to(ROOT)}:{line}: from {source} import {name}")
    assert not borrowed, "private names imported from other modules:\n" + "\n".join(borrowed)


@pytest.mark.parametrize(
    ("package", "forbidden"), [("geometry", ("landmarks", "slam")), ("landmarks", ("slam",))]
)
def test_dependencies_point_one_way(package, forbidden):
    upward = [
        f"{MODULES[m].relative_to(ROOT)}:{line}: imports {source}"
        for m in MODULES
        if m.split(".")[0] == package
        for source, _, line in _imports(m)
        if source.split(".")[0] in forbidden
    ]
    assert not upward, f"{package}/ must not import {' or '.join(forbidden)}:\n" + "\n".join(upward)


def test_lists_kept_in_two_places_agree():
    from landmarks.recognition.registry import METHODS
    from slam.cli import eval as eval_cli
    from slam.cli.loops import METHOD_NAMES
    from slam.evaluation import trajectory

    assert METHOD_NAMES == list(METHODS)
    assert tuple(eval_cli.ALIGNMENTS) == tuple(trajectory.ALIGNMENTS)


_MOVED_CHECK = """
import importlib, json, sys, warnings
import landmarks, slam
report = {}
for old, new in {**landmarks.MOVED_MODULES, **slam.MOVED_MODULES}.items():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        module = importlib.import_module(old)
    report[old] = {
        "warnings": [str(w.message) for w in caught if issubclass(w.category, DeprecationWarning)],
        "same_object": module is importlib.import_module(new),
        "in_sys_modules_as_new": sys.modules[old] is sys.modules[new],
        "spec": module.__spec__.name,
    }
print(json.dumps(report))
"""


def test_every_moved_module_imports_as_its_new_home_with_a_warning():
    # in a process of its own: importing the old names must not disturb this one's modules
    import landmarks
    import slam

    moved = {**landmarks.MOVED_MODULES, **slam.MOVED_MODULES}
    for old, new in moved.items():
        assert old not in MODULES, f"{old} is both a moved name and a module of the tree"
        assert new in MODULES, f"{old} moved to {new}, which is not a module of the tree"
    res = subprocess.run([sys.executable, "-c", _MOVED_CHECK], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    report = json.loads(res.stdout)
    assert list(report) == list(moved)
    wrong = {}
    for old, new in moved.items():
        r = report[old]
        expected = {"warnings": [f"{old} is now {new}"], "same_object": True, "in_sys_modules_as_new": True,
                    "spec": new}  # fmt: skip
        if r != expected:
            wrong[old] = r
    assert not wrong, f"old module names that do not import as their new home: {wrong}"


RENAMED = {
    # old module and name -> the object now answering it
    ("slam.graph", "optimise"): ("slam.backend.graph", "optimize"),
    ("slam.graph", "optimise_incremental"): ("slam.backend.graph", "optimize_incremental"),
    ("slam.graph", "OptimisationResult"): ("slam.backend.graph", "OptimizationResult"),
    ("slam.posegraph", "optimise"): ("slam.backend.posegraph", "optimize"),
    ("slam.posegraph", "initialise"): ("slam.backend.posegraph", "initialize"),
    ("slam.pipeline", "summarise"): ("slam.pipeline", "summarize"),
    ("slam.pipeline", "run_frontend"): ("slam.pipeline", "map_keyframes"),
    ("slam.pipeline", "run_doors"): ("slam.walls.stage", "run_doors"),
    ("slam.wall_planes", "optimise_with_walls"): ("slam.walls.planes", "optimize_with_walls"),
    ("slam.loop_eval", "Recogniser"): ("landmarks.recognition.registry", "Recognizer"),
    ("slam.cli", "cmd_run"): ("slam.cli.run", "cmd_run"),
    ("slam.eval_cli", "add_eval_parser"): ("slam.cli.eval", "add_parser"),
    ("landmarks", "normalise"): ("landmarks.affine_frame", "normalize"),
    ("landmarks.affine_frame", "normalise"): ("landmarks.affine_frame", "normalize"),
}


def test_renamed_names_answer_from_their_old_modules_with_a_warning():
    code = f"""
import importlib, json, warnings
out = []
for (old, name), (mod, new) in {sorted(RENAMED.items())!r}:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        value = getattr(importlib.import_module(old), name)
    out.append([old, name, value is getattr(importlib.import_module(mod), new),
                any(issubclass(w.category, DeprecationWarning) and name in str(w.message) for w in caught)])
print(json.dumps(out))
"""
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    wrong = [r for r in json.loads(res.stdout) if not (r[2] and r[3])]
    assert not wrong, f"old names that do not answer as their new object with a warning: {wrong}"


def test_building_the_parser_imports_nothing_heavy():
    heavy = ["numpy", "gtsam", "cv2", "open3d", "scipy", "matplotlib", "evo"]
    code = (
        "import json, sys; import slam.cli; slam.cli.build_parser(); "
        f"print(json.dumps([m for m in {heavy!r} if m in sys.modules]))"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout) == [], "slam --help would import these"


def test_modules_of_slam_are_small():
    lengths = {m: len(p.read_text().splitlines()) for m, p in MODULES.items() if m.split(".")[0] == "slam"}
    longest = max(lengths, key=lengths.get)
    too_long = sorted((n, m) for m, n in lengths.items() if n > MAX_MODULE_LINES)
    assert not too_long, (
        f"modules of slam/ over {MAX_MODULE_LINES} lines: {too_long} (longest: {longest}, {lengths[longest]})"
    )
