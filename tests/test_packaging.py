"""Packaging: the folders formulations/ and solvers/ install under the mpcbench namespace.

The wheel holds ``mpcbench.formulations`` and ``mpcbench.solvers`` (pyproject's
``package-dir`` mapping) and no generic top-level names; every package folder and every
data file it needs is declared; no module imports the old top-level names; a source
checkout on ``PYTHONPATH`` resolves the same names as an install.
"""

from __future__ import annotations

import ast
import fnmatch
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
SETUPTOOLS = PYPROJECT["tool"]["setuptools"]
FOLDERS = {"mpcbench": "mpcbench", "mpcbench.formulations": "formulations",
           "mpcbench.solvers": "solvers"}


def _package_folders() -> dict[str, Path]:
    """Installed package name -> its folder in the repository."""
    out = {}
    for name, folder in FOLDERS.items():
        for init in sorted((ROOT / folder).rglob("__init__.py")):
            rel = init.parent.relative_to(ROOT / folder)
            out[".".join([name, *rel.parts])] = init.parent
    return out


def test_the_mapping_names_the_three_folders():
    assert SETUPTOOLS["package-dir"] == FOLDERS


def test_every_package_folder_is_declared():
    assert set(SETUPTOOLS["packages"]) == set(_package_folders())


def test_every_data_file_of_a_package_is_declared():
    data = SETUPTOOLS["package-data"]
    undeclared = []
    for name, folder in _package_folders().items():
        for path in folder.rglob("*"):
            rel = path.relative_to(folder)
            in_subpackage = len(rel.parts) > 1 and (folder / rel.parts[0] / "__init__.py").is_file()
            if (path.is_dir() or path.suffix in (".py", ".pyc", ".so") or in_subpackage
                    or "__pycache__" in rel.parts):
                continue  # a sub-package's files are checked under its own name
            if not any(fnmatch.fnmatch(str(rel), pattern) for pattern in data.get(name, [])):
                undeclared.append(f"{name}: {rel}")
    assert not undeclared, undeclared


def test_no_module_imports_the_generic_top_level_names():
    offenders = []
    for folder in ("mpcbench", "formulations", "solvers", "tests", "benchmarks"):
        for path in (ROOT / folder).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                         else [node.module or ""] if isinstance(node, ast.ImportFrom)
                         and not node.level else [])
                if any(n.split(".")[0] in ("formulations", "solvers") for n in names):
                    offenders.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert not offenders, offenders


def test_entry_points_name_modules_under_the_namespace():
    for group in ("mpcbench.formulations", "mpcbench.solvers"):
        for target in PYPROJECT["project"]["entry-points"][group].values():
            assert target.startswith(group + "."), target


def test_a_source_checkout_resolves_the_namespace(tmp_path):
    """The repository on PYTHONPATH, run from elsewhere: the plugin modules come from
    its own folders, and the generic names are not importable from it."""
    code = ("import importlib.util, pkgutil, mpcbench, mpcbench.formulations.canal as c,"
            " mpcbench.solvers.sqp as s;"
            "print(c.__file__); print(s.__file__);"
            "print(importlib.util.find_spec('mpcbench.formulations.sensing') is not None);"
            "print(importlib.util.find_spec('mpcbench.tests') is None"
            " and importlib.util.find_spec('mpcbench.mpcbench') is None"
            " and 'tests' not in {m.name for m in pkgutil.iter_modules(mpcbench.__path__)})")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, text=True,
                         capture_output=True, check=True).stdout.split()
    assert Path(out[0]) == ROOT / "formulations" / "canal" / "__init__.py"
    assert Path(out[1]) == ROOT / "solvers" / "sqp" / "__init__.py"
    assert out[2] == "True"
    assert out[3] == "True"  # only the two folders: the rest of the checkout stays outside


def test_the_wheel_holds_the_namespace_and_its_data_only(tmp_path):
    tree = tmp_path / "tree"
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, text=True, capture_output=True,
                           check=True).stdout.split()
    for rel in files:  # a clean copy: the build writes build/ and egg-info beside it
        if (ROOT / rel).is_file():
            (tree / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / rel, tree / rel)
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                    "-q", "-w", str(tmp_path / "dist"), str(tree)], check=True,
                   capture_output=True)
    (wheel,) = (tmp_path / "dist").glob("mpcbench-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert tops == {"mpcbench"}, tops
    for needed in ("mpcbench/formulations/canal/networks/1d.toml",
                   "mpcbench/solvers/cgmres/fdgmres.c", "mpcbench/data/quick.toml",
                   "mpcbench/formulations/sensing/model.py", "mpcbench/solvers/casadi_nlp.py"):
        assert needed in names, needed
