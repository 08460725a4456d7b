"""The layer order of pyproject.toml's import-linter contracts holds, and the checker can fail.

Layers (top to bottom): interfaces > diagnose > learning > data > models > flayer > modules >
kernels > numerics > common; the service (semidae.app) sits on the core. A module importing
from a layer above its own breaks CI here.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

importlinter_cli = pytest.importorskip("importlinter.cli")

ROOT = Path(__file__).resolve().parents[1]


def _lint(config: Path) -> int:
    return importlinter_cli.lint_imports(config_filename=str(config), no_cache=True, no_logo=True)


def test_layer_contracts_are_kept():
    assert _lint(ROOT / "pyproject.toml") == 0


def test_an_upward_import_is_caught(tmp_path):
    """The same contract with two layers swapped must be reported broken (kernels use numerics)."""
    text = (ROOT / "pyproject.toml").read_text()
    swapped = text.replace('"semidae.core.kernels",\n    "semidae.core.numerics",',
                           '"semidae.core.numerics",\n    "semidae.core.kernels",')
    assert swapped != text
    config = tmp_path / "pyproject.toml"
    config.write_text(swapped)
    assert _lint(config) != 0


def _imports(path: Path) -> list[str]:
    names = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            names.append(node.module or "")
    return names


@pytest.mark.parametrize("folder", ["tests", "benchmarks", "core", "app"])
def test_everything_imports_through_the_semidae_namespace(folder):
    bad = [(str(p.relative_to(ROOT)), n) for p in (ROOT / folder).rglob("*.py")
           for n in _imports(p) if re.match(r"(core|app|static)(\.|$)", n)]
    assert not bad, bad


@pytest.mark.slow
def test_the_wheel_installs_one_namespace_and_no_test_code(tmp_path):
    """``pip install .`` puts ``semidae`` and nothing else at top level; test-only code stays out."""
    import subprocess
    import sys
    import zipfile

    out = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q",
                          "-w", str(tmp_path), str(ROOT)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    (wheel,) = tmp_path.glob("semidae-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert top == {"semidae"}, top
    info = next(n for n in names if n.endswith(".dist-info/top_level.txt"))
    assert zipfile.ZipFile(wheel).read(info).decode().split() == ["semidae"]
    assert not [n for n in names if "/tests/" in n or n.endswith(("fakes.py", "loadtest.py"))]
    assert "semidae/core/flayer/native_radau.c" in names and "semidae/app/static/index.html" in names
