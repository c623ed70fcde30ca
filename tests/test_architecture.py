"""The architecture is enforced, not described: import contracts, strict typing, module size.

The contracts live in ``pyproject.toml`` (``[tool.importlinter]``); each check is also run on a
copy of the package with a deliberate violation, so a contract that silently stopped checking
would fail here.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
QT_FREE = [
    "core",
    "control",
    "devices",
    "console",
    "engine",
    "inspection",
    "survey",
    "measurement",
    "planning",
]
#: checked by mypy --strict with every error reported (the others: see pyproject.toml)
STRICT = [
    "core",
    "control",
    "console",
    "inspection",
    "survey",
    "planning",
    "measurement",
    "devices",
]
MAX_LINES = 500
#: Temporary exceptions, each with its owner (issue 11); an entry must leave the list as soon
#: as its file is split (the next test checks that).
# none left: worker.py and grippers.py (w11), modes.py and teleop.py (c11) were split
TOO_LONG_FOR_NOW: set[str] = set()


def _lint_imports(cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(cwd)}
    return subprocess.run(
        [str(BIN / "lint-imports"), "--no-cache"],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )


def test_the_import_contracts_hold():
    result = _lint_imports(ROOT)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "0 broken" in result.stdout


@pytest.fixture(scope="module")
def package_copy(tmp_path_factory):
    """A copy of the package and its contracts, to break on purpose."""
    root = tmp_path_factory.mktemp("arch")
    shutil.copytree(ROOT / "ppcm_gui", root / "ppcm_gui", ignore=shutil.ignore_patterns("*.pyc"))
    shutil.copy(ROOT / "pyproject.toml", root / "pyproject.toml")
    return root


@pytest.mark.parametrize(
    ("module", "source", "broken"),
    [
        ("core/_bad.py", "import PySide6\n", "Qt, pyqtgraph and OpenGL only in the GUI modules"),
        ("control/_bad.py", "import pyqtgraph\n", "Qt, pyqtgraph and OpenGL only"),
        ("core/_bad.py", "from ppcm_gui.control import worker\n", "Layers"),
        ("devices/_bad.py", "from ppcm_gui.control import worker\n", "Layers"),
        ("widgets/_bad.py", "from ppcm_gui.devices import camera\n", "Widgets never touch"),
        (
            "control/_bad.py",
            "def f():\n    from ppcm_gui.devices.sim import plant\n",
            "Control is independent of the simulator",
        ),
    ],
)
def test_a_deliberate_violation_breaks_its_contract(package_copy, module, source, broken):
    bad = package_copy / "ppcm_gui" / module
    bad.write_text(source)
    try:
        result = _lint_imports(package_copy)
    finally:
        bad.unlink()
    assert result.returncode != 0
    report = result.stdout.split("Broken contracts", 1)[-1]
    assert broken in report and "_bad" in report, result.stdout


def _mypy(cwd: Path, *paths: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(BIN / "mypy"), "--no-incremental", *paths],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=900,
    )


def test_mypy_passes_over_the_qt_free_packages():
    """core, control, console, inspection, survey, planning and devices outside devices/sim
    are --strict; the packages still listed in pyproject's not-yet-strict override are analysed
    (their imports must resolve) but their own errors are not reported yet."""
    result = _mypy(ROOT, *(f"ppcm_gui/{p}" for p in QT_FREE))
    assert result.returncode == 0, result.stdout + result.stderr


@pytest.mark.parametrize("package", ["core", "control", "console", "devices"])
def test_a_type_error_in_a_strict_package_fails_mypy(package_copy, package):
    bad = package_copy / "ppcm_gui" / package / "_bad.py"
    bad.write_text("def f(x):\n    return x\n\n\nn: int = 'one'\n")
    try:
        result = _mypy(package_copy, f"ppcm_gui/{package}")
    finally:
        bad.unlink()
    assert result.returncode != 0
    assert "_bad.py:1" in result.stdout and "no-untyped-def" in result.stdout
    assert "_bad.py:5" in result.stdout and "assignment" in result.stdout


def _production_modules() -> list[Path]:
    return sorted((ROOT / "ppcm_gui").rglob("*.py"))


def test_no_production_module_is_over_500_lines():
    too_long = {}
    for path in _production_modules():
        rel = path.relative_to(ROOT).as_posix()
        lines = len(path.read_text(encoding="utf-8").splitlines())
        if lines > MAX_LINES and rel not in TOO_LONG_FOR_NOW:
            too_long[rel] = lines
    assert not too_long, f"modules over {MAX_LINES} lines: {too_long}"


def test_every_temporary_exception_is_still_needed():
    """An exception whose file was split (or removed) must leave the list."""
    stale = []
    for rel in sorted(TOO_LONG_FOR_NOW):
        path = ROOT / rel
        if not path.exists() or len(path.read_text(encoding="utf-8").splitlines()) <= MAX_LINES:
            stale.append(rel)
    assert not stale, f"no longer over {MAX_LINES} lines, remove from TOO_LONG_FOR_NOW: {stale}"


def test_every_internal_import_resolves_even_inside_functions():
    """A lazy import of a moved module fails only when its branch runs; find it statically."""
    import ast
    import importlib.util

    missing = []
    for folder in ("ppcm_gui", "tests", "benchmarks"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                elif isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                else:
                    continue
                for name in names:
                    if name.startswith("ppcm_gui") and importlib.util.find_spec(name) is None:
                        missing.append(f"{path.relative_to(ROOT)}:{node.lineno} {name}")
    assert not missing, missing


def test_no_strict_package_hides_in_the_not_yet_strict_override():
    import tomllib

    mypy = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["mypy"]
    hidden = [
        module
        for override in mypy.get("overrides", [])
        if override.get("ignore_errors")
        for module in override["module"]
        for package in STRICT
        if module.startswith(f"ppcm_gui.{package}")
    ]
    # the one documented exception: the simulator (see pyproject.toml)
    assert hidden == ["ppcm_gui.devices.sim.*"], hidden
