"""The layout holds: imports go one way between subpackages, the library never imports the CLI, report/ only writes,
and the query loop exists once."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "eqrl_offline"
# lower rank = lower layer; an import may only go to a strictly lower rank (same package aside)
RANK = {"errors": 0, "stats": 0, "naming": 0, "quiet": 0, "fsutil": 0.5, "ranges": 0.5, "checkpoint": 0.7,
        "data": 1, "sampler": 2, "proxy": 3, "eqrl": 4, "sim": 5, "online": 5.2, "finetune": 5.5, "scale": 6, "report": 7, "analysis": 8, "viz": 8,
        "experiments": 9, "latency": 0.5, "numerics": 0.05,
        "__init__": 0.1}  # the package __init__ may import only the base (it pins numerics before any torch import)


def unit(path: Path) -> str:
    rel = path.relative_to(ROOT)
    return rel.parts[0] if len(rel.parts) > 1 else rel.stem


def imports() -> list[tuple[str, str, str]]:
    """(importing unit, imported unit or 'eqrl_cli', file) for every import in the package, lazy ones included."""
    out = []
    for f in sorted(ROOT.rglob("*.py")):
        for node in ast.walk(ast.parse(f.read_text())):
            names = [node.module] if isinstance(node, ast.ImportFrom) and node.module and node.level == 0 else (
                [a.name for a in node.names] if isinstance(node, ast.Import) else [])
            for m in names:
                parts = m.split(".")
                if parts[0] == "eqrl_cli":
                    out.append((unit(f), "eqrl_cli", str(f.relative_to(ROOT))))
                elif parts[0] == "eqrl_offline" and len(parts) > 1:
                    out.append((unit(f), parts[1], str(f.relative_to(ROOT))))
    return out


def test_every_unit_has_a_rank():
    units = {unit(f) for f in ROOT.rglob("*.py") if f.name != "__init__.py" or f.parent != ROOT}
    assert units - {"__init__"} <= set(RANK), units - set(RANK)


def test_no_module_imports_the_cli():
    bad = [(a, f) for a, b, f in imports() if b == "eqrl_cli"]
    assert not bad, bad


def test_imports_go_one_way():
    bad = [f"{f}: {a} -> {b}" for a, b, f in imports() if b != "eqrl_cli" and a != b and RANK[b] >= RANK[a]]
    assert not bad, "\n".join(bad)


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """A cycle of the directed graph as the list of its nodes (first node repeated at the end), or None."""
    state: dict[str, int] = {}

    def visit(n: str, path: list[str]) -> list[str] | None:
        state[n] = 1
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return [*path[path.index(m):], n, m] if m in path else [n, m]
            if m not in state and (loop := visit(m, [*path, n])):
                return loop
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state and (loop := visit(n, [])):
            return loop
    return None


def test_no_import_cycle_between_subpackages():
    graph: dict[str, set[str]] = {}
    for a, b, _ in imports():
        if b != "eqrl_cli" and a != b:
            graph.setdefault(a, set()).add(b)
    loop = find_cycle(graph)
    assert loop is None, "import cycle: " + " -> ".join(loop)


def test_report_only_writes():
    """report/ modules import no simulator, sampler, method, store or scale code: they turn dicts into files."""
    bad = [f"{f}: {b}" for a, b, f in imports() if a == "report" and b in ("sim", "sampler", "eqrl", "data", "scale", "analysis")]
    assert not bad, bad


def test_the_query_loop_exists_once():
    """Only sim/elastic_loop.py commits chunks (``.commit =``) and calls the scheduler per query in a loop over envs."""
    hits = [str(f.relative_to(ROOT)) for f in ROOT.rglob("*.py") if ".commit = " in f.read_text() or "s.commit" in f.read_text()]
    assert hits == ["sim/elastic_loop.py"], hits
    users = sorted(str(f.relative_to(ROOT)) for f in ROOT.rglob("*.py") if "run_episodes(" in f.read_text())
    assert users == ["experiments/lerobot_agreement.py", "finetune/loop.py", "online/loop.py", "online/pool.py", "sim/branching.py", "sim/elastic_loop.py",
                     "sim/evaluate.py", "viz/trajectory.py"], users


def test_every_subpackage_is_found_for_the_wheel():
    import tomllib

    from setuptools import find_packages

    find = tomllib.loads((ROOT.parent / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]["find"]
    listed = set(find_packages(str(ROOT.parent), include=find["include"]))
    found = {"eqrl_offline", "eqrl_cli"} | {"eqrl_offline." + p.parent.relative_to(ROOT).as_posix().replace("/", ".")
                                            for p in ROOT.rglob("__init__.py") if p.parent != ROOT}
    assert found <= listed, found - listed
    assert listed <= found, listed - found  # nothing but our packages: not tests/, scripts/ or the data folders


@pytest.mark.slow
def test_the_wheel_holds_every_subpackage(tmp_path):
    """A regular (non-editable) wheel: every subpackage of eqrl_offline and the CLI are in it."""
    import subprocess
    import sys
    import zipfile

    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(tmp_path),
                        str(ROOT.parent)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    (whl,) = tmp_path.glob("eqrl_offline-*.whl")
    names = set(zipfile.ZipFile(whl).namelist())
    want = {f"eqrl_offline/{p.relative_to(ROOT).as_posix()}" for p in ROOT.rglob("*.py")}
    assert want <= names, sorted(want - names)[:5]
    assert "eqrl_cli/main.py" in names and "eqrl_cli/options.py" in names


def test_no_import_circle_between_files():
    """No two files import each other, even lazily or for type checking only (a circle between files is a module
    that should be split or merged)."""
    graph: dict[str, set[str]] = {}
    names = {".".join(f.relative_to(ROOT.parent).with_suffix("").parts).removesuffix(".__init__")
             for f in ROOT.rglob("*.py")}
    for f in sorted(ROOT.rglob("*.py")):
        me = ".".join(f.relative_to(ROOT.parent).with_suffix("").parts).removesuffix(".__init__")
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                cands = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                cands = [a.name for a in node.names]
            else:
                continue
            graph.setdefault(me, set()).update(c for c in cands if c in names and c != me)
    loop = find_cycle(graph)
    assert loop is None, "import circle: " + " -> ".join(loop)


def test_the_cycle_finder_finds_a_circle_and_passes_a_tree():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"b"}}) == ["b", "c", "b"]
