"""The learning library (``agents``) never imports the paper application (``agents.paper``):
an AST scan of every library module's imports, and a fresh interpreter that imports them all."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

AGENTS = Path(__file__).resolve().parents[1] / "agents"
#: The command line sits on top of both, as the console script.
ON_TOP = {"cli.py"}


def _library_modules() -> list[Path]:
    return sorted(p for p in AGENTS.glob("*.py") if p.name not in ON_TOP)


def _imports_paper(path: Path) -> list[str]:
    """The import statements of ``path`` that name agents.paper (absolute or relative)."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            module = node.module or ""
            if node.level == 1:  # from .X import ... inside agents/
                module = f"agents.{module}" if module else "agents"
            names = [module] + ([f"{module}.{a.name}" for a in node.names]
                                if module == "agents" else [])
        else:
            continue
        found += [f"{path.name}:{node.lineno}: {n}" for n in names
                  if n == "agents.paper" or n.startswith("agents.paper.")]
    return found


def test_the_scan_sees_a_paper_import(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("def f():\n    from .paper.reproduce import plan_runs\n"
                   "from agents import paper\n")
    assert len(_imports_paper(bad)) == 2


def test_no_library_module_imports_the_paper_application():
    modules = _library_modules()
    assert len(modules) > 10  # the scan looked at the library
    offenders = [line for p in modules for line in _imports_paper(p)]
    assert offenders == []


def test_importing_the_library_loads_no_paper_module():
    names = [f"agents.{p.stem}" for p in _library_modules() if p.stem != "__init__"]
    code = ("import importlib, sys\n"
            f"for name in {names!r}:\n    importlib.import_module(name)\n"
            "print(sorted(m for m in sys.modules if m.startswith('agents.paper')))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert res.stdout.strip() == "[]"


def test_every_module_of_the_package_imports():
    """Every module of ``agents`` and ``pymunk_fair`` imports: a relative import left pointing
    at a module that moved fails here, not first in a user's command."""
    import importlib
    import pkgutil

    import agents
    import pymunk_fair

    names = [info.name for pkg in (agents, pymunk_fair)
             for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + ".")]
    assert "agents.paper.fen_readings" in names and "pymunk_fair.assign.batch" in names
    failed = []
    for name in names:
        if name == "agents.cli" or name.endswith("__main__"):
            continue  # entry points: imported by the CLI tests
        try:
            importlib.import_module(name)
        except ImportError as exc:
            if "ray" in str(exc) or "numba" in str(exc):
                continue  # optional extras
            failed.append(f"{name}: {exc}")
    assert not failed, "\n".join(failed)
