"""The layers of ARCHITECTURE.md hold: the import-linter contracts in pyproject.toml are kept.

The same check from a shell, with its full report: ``lint-imports`` in the repository root.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def lint_imports(root: Path, config: Path) -> subprocess.CompletedProcess:
    """``lint-imports --config CONFIG`` on the packages under ``root`` (first on the path, so this tree is the one
    analysed, not an installed copy), without a cache."""
    code = (f"from importlinter.cli import lint_imports; "
            f"raise SystemExit(lint_imports(config_filename={str(config)!r}, cache_dir=None, no_logo=True))")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run([sys.executable, "-c", code], cwd=root, env=env, capture_output=True, text=True, timeout=300)


def test_the_layers_and_acyclic_packages_hold():
    run = lint_imports(REPO, REPO / "pyproject.toml")
    assert run.returncode == 0, run.stdout + run.stderr
    assert "Contracts: 2 kept, 0 broken." in run.stdout, run.stdout


def test_an_upward_import_breaks_the_build(tmp_path):
    """The check fails on what it should: a core module importing the simulation, and a cycle."""
    for name, text in {"core/__init__.py": "", "core/a.py": "import core.b\n", "core/b.py": "import core.a\n",
                       "sim/__init__.py": "", "sim/env.py": "", "core/c.py": "from sim import env\n"}.items():
        (tmp_path / name).parent.mkdir(exist_ok=True)
        (tmp_path / name).write_text(text)
    config = tmp_path / "pyproject.toml"
    config.write_text(textwrap.dedent("""
        [tool.importlinter]
        root_packages = ["core", "sim"]
        [[tool.importlinter.contracts]]
        name = "layers"
        type = "layers"
        layers = ["sim", "core"]
        [[tool.importlinter.contracts]]
        name = "acyclic"
        type = "acyclic_siblings"
        ancestors = ["core"]
    """))
    run = lint_imports(tmp_path, config)
    assert run.returncode != 0
    assert "core.c -> sim.env" in run.stdout and "Contracts: 0 kept, 2 broken." in run.stdout, run.stdout


def test_every_module_has_a_layer():
    """A new module of ``reranker`` is placed in a layer (unplaced modules are not checked by the contract)."""
    config = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]
    layers = next(c["layers"] for c in config if c["type"] == "layers")
    placed = {m.strip() for layer in layers for m in layer.replace("|", ":").split(":")}
    top = {p.stem for p in (REPO / "reranker").glob("*.py") if p.stem != "__init__"}
    top |= {p.parent.name for p in (REPO / "reranker").glob("*/__init__.py")}
    assert sorted(f"reranker.{m}" for m in top if f"reranker.{m}" not in placed) == []


def _loaded_after(statement: str, modules: tuple[str, ...]) -> list[str]:
    """Which of ``modules`` a fresh interpreter has in ``sys.modules`` after running ``statement``."""
    code = f"import sys; {statement}; print(' '.join(m for m in {modules!r} if m in sys.modules))"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    run = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    return run.stdout.split()


def test_importing_the_package_and_the_plugin_stays_light():
    """ARCHITECTURE.md's 'Imports inside functions': ``import reranker`` loads neither torch nor Pinocchio nor
    MuJoCo, and the LeRobot plugin (which LeRobot's CLIs import) loads no Pinocchio, MuJoCo or scorer model
    (torch comes with LeRobot itself)."""
    heavy = ("torch", "pinocchio", "mujoco", "reranker.scorer.model", "reranker.feasibility.checker")
    assert _loaded_after("import reranker", heavy) == []
    assert _loaded_after("import lerobot_policy_reranker", heavy) == ["torch"]
