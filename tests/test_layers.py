"""The package's imports run one way: model → filter → reference/metric → cycle → experiment →
CLI/plots, with filters/ and models/ never importing each other and the library core free of
matplotlib and rich. The check parses every module's imports (function-level ones included,
``if TYPE_CHECKING:`` blocks excluded) and fails on a forbidden edge."""
from __future__ import annotations

import ast
from pathlib import Path

import genfilter

# a module may import from its own rank or below; higher ranks sit on top
RANK = {
    "_version": 0, "errors": 0, "_validate": 0, "_torch": 0, "params": 0, "resampling": 0,
    "nn": 1, "integrate": 1, "roots": 1, "presets": 1, "problems": 1, "gaussianity": 1, "structure": 1,
    "io": 1,                      # observation series and ensembles in and out of files
    "models": 2, "filters": 2,    # models/loading (a user's model from module:Class or file.py:Class) included
    "reference": 3, "metrics": 3,
    "plots": 4, "cycle": 4,       # cycle: the forecast-analysis cycle and its scoring (run, assimilate)
    "experiment": 5,
    "cli": 7,                     # the package: common, runs, bench, benchmark, sweeps, tune, console
}
APART = {frozenset({"models", "filters"})}
FRONT_END_ONLY = {"matplotlib": {"plots", "experiment", "cli"}, "rich": {"cli"}}


def _unit(module: str) -> str:
    """'genfilter.filters.otf' -> 'filters'."""
    return module.split(".")[1] if module.count(".") else ""


def _imports(path: Path, package: str):
    tree = ast.parse(path.read_text())
    skip: set[int] = set()
    for node in ast.walk(tree):  # drop `if TYPE_CHECKING:` bodies
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip.update(id(n) for b in node.body for n in ast.walk(b))
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
                if not node.module:  # from .. import x, y: each name is a module or a symbol of base
                    for a in node.names:
                        yield f"{mod}.{a.name}", node.lineno
                    continue
                yield mod, node.lineno
            else:
                yield node.module, node.lineno


def forbidden_edges(root: Path) -> list[str]:
    """Every import in the package under ``root`` that runs against the layers."""
    bad = []
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root.parent).with_suffix("")
        parts = list(rel.parts)
        module = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        package = ".".join(parts[:-1]) if parts[-1] != "__init__" else module
        src = _unit(module)
        if not src:   # the package's own __init__: the public facade
            continue
        for target, line in _imports(path, package):
            top = target.split(".")[0]
            if top in FRONT_END_ONLY and src not in FRONT_END_ONLY[top]:
                bad.append(f"{rel}:{line}: {src} imports {top} (front end only)")
            if top != root.name:
                continue
            dst = _unit(target) or "(package root)"
            if dst == "(package root)" or dst not in RANK or src not in RANK:
                bad.append(f"{rel}:{line}: {module} imports {target} (unranked)")
            elif frozenset({src, dst}) in APART:
                bad.append(f"{rel}:{line}: {src} imports {dst} (kept apart)")
            elif RANK[dst] > RANK[src]:
                bad.append(f"{rel}:{line}: {src} (rank {RANK[src]}) imports {dst} (rank {RANK[dst]})")
    return bad


def test_the_package_imports_run_one_way():
    assert forbidden_edges(Path(genfilter.__file__).parent) == []


def test_the_check_catches_a_forbidden_edge(tmp_path):
    """The checker itself must fail on an upward import, a models↔filters edge and a core matplotlib."""
    pkg = tmp_path / "genfilter"
    (pkg / "nn").mkdir(parents=True)
    (pkg / "models").mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "nn" / "__init__.py").write_text("")
    (pkg / "nn" / "train.py").write_text("def f():\n    from ..filters.base import NonFiniteError\n")
    (pkg / "models" / "__init__.py").write_text("from ..filters import make\n")
    (pkg / "metrics.py").write_text("import matplotlib\nfrom typing import TYPE_CHECKING\n"
                                    "if TYPE_CHECKING:\n    from .experiment import run\n")
    bad = forbidden_edges(pkg)
    assert any("nn (rank 1) imports filters" in b for b in bad)
    assert any("models imports filters (kept apart)" in b for b in bad)
    assert any("metrics imports matplotlib" in b for b in bad)
    assert not any("experiment" in b for b in bad)   # TYPE_CHECKING imports do not count


def _units(root: Path) -> set[str]:
    """The package's units: its top-level modules and subpackages."""
    return {p.stem for p in root.glob("*.py") if p.stem != "__init__"} | \
        {p.name for p in root.iterdir() if (p / "__init__.py").exists()}


def test_every_unit_has_a_rank():
    """A new module or subpackage must take its place in the table, or its imports go unchecked."""
    assert sorted(_units(Path(genfilter.__file__).parent) - set(RANK)) == []
