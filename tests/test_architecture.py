"""The architecture contract (docs/architecture.md): one-way imports, checked on the real import graph.

``lint-imports`` (import-linter, configured in pyproject.toml) holds the layers and the forbidden imports;
``make test`` runs it before pytest. Here: the module graph has no import cycle (grimp, import-linter's
graph library, sees module-level, function-local and TYPE_CHECKING imports alike), the contracts pass on
the tree, and they fail on a copy of the tree with deliberately wrong imports added, each one named.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import grimp
import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
PACKAGES = ("omnifit", "omnifit_eval", "omnifit_model", "omnifit_data")

#: import cycles allowed for now, each as its exact edges (importer -> imported); each goes with the move
#: that removes it. None is left.
KNOWN_CYCLES: tuple[frozenset[tuple[str, str]], ...] = ()


@pytest.fixture(scope="module")
def graph() -> grimp.ImportGraph:
    return grimp.build_graph(*PACKAGES, cache_dir=None)


def _cycles(graph: grimp.ImportGraph) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative), each sorted."""
    adj = {m: sorted(graph.find_modules_directly_imported_by(m)) for m in sorted(graph.modules)}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    for root in adj:
        if root in index:
            continue
        work = [(root, iter(adj[root]))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(adj[w])))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    x = stack.pop()
                    on_stack.discard(x)
                    comp.append(x)
                    if x == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def _edges(graph: grimp.ImportGraph, comp: list[str]) -> frozenset[tuple[str, str]]:
    inside = set(comp)
    return frozenset((a, b) for a in comp for b in graph.find_modules_directly_imported_by(a) if b in inside)


def test_the_cycle_finder_finds_a_cycle():
    g = grimp.ImportGraph()
    for m in ("p", "p.a", "p.b", "p.c"):
        g.add_module(m)
    g.add_import(importer="p.a", imported="p.b")
    g.add_import(importer="p.b", imported="p.c")
    assert _cycles(g) == []
    g.add_import(importer="p.c", imported="p.a")  # e.g. a function-local import back
    assert _cycles(g) == [["p.a", "p.b", "p.c"]]


def test_no_import_cycle_among_project_modules(graph):
    found = {_edges(graph, c): c for c in _cycles(graph)}
    unknown = [
        f"{' <-> '.join(c)}: " + ", ".join(f"{a} -> {b}" for a, b in sorted(e))
        for e, c in found.items() if e not in KNOWN_CYCLES
    ]
    assert not unknown, "import cycles:\n" + "\n".join(unknown)
    gone = [sorted(e) for e in KNOWN_CYCLES if e not in found]
    assert not gone, f"known cycles no longer there (remove them from KNOWN_CYCLES): {gone}"


def test_no_command_module_in_the_library(graph):
    """Every command lives in omnifit.commands."""
    stray = sorted(m for m in graph.modules if m.endswith(".cli") and not m.startswith("omnifit."))
    assert stray == []


def _lint(src: Path, cwd: Path) -> subprocess.CompletedProcess:
    """``lint-imports`` with the repository's contracts on the packages under ``src``."""
    code = (
        "import sys\n"
        f"sys.path.insert(0, {str(src)!r})\n"
        # an editable install's import hook would find the installed tree before the copy
        "sys.meta_path[:] = [f for f in sys.meta_path if 'editable' not in repr(f).lower()]\n"
        "from importlinter.cli import lint_imports\n"
        f"sys.exit(lint_imports(config_filename={str(ROOT / 'pyproject.toml')!r}, no_cache=True, no_logo=True))\n"
    )
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True, timeout=300)


def _copy_sources(dst: Path) -> Path:
    def not_python(folder, names):
        return [n for n in names if n == "__pycache__" or n.endswith(".egg-info")
                or (not n.endswith(".py") and not (Path(folder) / n).is_dir())]

    for pkg in PACKAGES:
        shutil.copytree(SRC / pkg, dst / pkg, ignore=not_python)
    return dst


def test_the_contracts_hold_on_this_tree(tmp_path):
    r = _lint(SRC, tmp_path)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert "Contracts: 6 kept, 0 broken." in r.stdout


def test_the_contracts_fail_on_upward_imports(tmp_path):
    """A copy of the tree with one wrong import per contract, most inside functions: each is named."""
    src = _copy_sources(tmp_path / "src")
    assert _lint(src, tmp_path).returncode == 0  # the copy alone passes
    bad = {
        "omnifit_data/paths.py": "\n\ndef _upward():\n    from omnifit_model.infer import OmniFitPipeline\n\n"
                                 "    return OmniFitPipeline\n",
        "omnifit_data/body/regions.py": "\n\ndef _sideways():\n    from omnifit_data.shards import reader\n\n    return reader\n",
        "omnifit_model/net/blocks.py": "\nfrom omnifit_model.train import losses  # noqa: E402,F401\n",
        "omnifit_data/lazy.py": "\n\ndef _helper():\n    from omnifit_data import progress\n\n    return progress\n",
        "omnifit_model/fitting/kernels.py": "\n\ndef _back():\n    from omnifit_model.fitting import api\n\n    return api\n",
        "omnifit_model/upright.py": "\n\ndef _demo():\n    from omnifit_model.testing import objects\n\n    return objects\n",
    }
    for rel, text in bad.items():
        with open(src / rel, "a") as f:
            f.write(text)
    r = _lint(src, tmp_path)
    out = " ".join(r.stdout.split())
    assert r.returncode == 1, out[-3000:]
    assert "Contracts: 0 kept, 6 broken." in out
    assert "omnifit_data.paths -> omnifit_model.infer" in out  # the layers, function-local
    assert "omnifit_data.body.regions -> omnifit_data.shards.reader" in out  # body imports nothing else
    assert "omnifit_model.net.blocks -> omnifit_model.train.losses" in out  # net does not import train
    assert "omnifit_data.lazy -> omnifit_data.progress" in out  # the one module body may use stays alone
    assert "omnifit_model.upright -> omnifit_model.testing.objects" in out  # the test support stays out of the library
    assert "No cycles are allowed in omnifit_model.fitting" in out  # a cycle: the kernels call back into the entry point
    assert "No cycles are allowed in omnifit_data." in out and "- .body -> .shards" in out  # and body <-> shards
