"""The package as users get it: the built wheel, installed non-editable, run outside the checkout.

An editable install (``scripts/setup.sh``) puts the source tree on the path, so it cannot see a
sub-package or a data file that the wheel leaves out.  These tests build the wheel from a copy
of the tree, check that it holds every module and the package data, install it into a fresh
virtual environment (which reuses this environment's installed dependencies, but not the
editable install of this project), and run the ``slam`` command there from a directory outside
the checkout.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import site
import subprocess
import sys
import sysconfig
import tomllib
import zipfile
from importlib.metadata import version as metadata_version
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("slam", "landmarks", "geometry")
PACKAGE_DATA = ("slam/py.typed",)
# the smallest hallway that runs every stage quickly (~3-4 s of CPU; 160x120 takes ~11 s)
SMALL_RUN = "synthetic:hallway?size=small&laps=2&resolution=80x60"


def _source_files() -> set[str]:
    """Every file of the source packages, as wheel paths (``slam/io/tum.py``), without caches."""
    files = set()
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*"):
            rel = path.relative_to(ROOT)
            if path.is_file() and "__pycache__" not in rel.parts and not rel.name.startswith("."):
                if path.suffix not in (".pyc", ".pyo"):
                    files.add(rel.as_posix())
    return files


def _check_build_backend() -> None:
    """Fail with the fix when this environment's setuptools is older than pyproject.toml needs
    (the build runs without isolation, against the installed setuptools, so needs no network)."""
    requires = tomllib.loads((ROOT / "pyproject.toml").read_text())["build-system"]["requires"]
    try:
        from packaging.requirements import Requirement
    except ImportError:  # pragma: no cover - packaging comes with the dependencies
        return
    for text in requires:
        req = Requirement(text)
        try:
            installed = metadata_version(req.name)
        except Exception:
            pytest.fail(f"build requirement {text!r} is not installed: run scripts/setup.sh")
        if not req.specifier.contains(installed, prereleases=True):
            pytest.fail(f"build requirement {text!r}, installed {installed}: run scripts/setup.sh")


def _clean_env() -> dict[str, str]:
    """The environment for the installed command: nothing that points Python at the checkout."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
    env["PYTHONNOUSERSITE"] = "1"
    env["PYTHONSAFEPATH"] = "1"
    return env


def _wheel_version(wheel: Path) -> str:
    with zipfile.ZipFile(wheel) as z:
        (name,) = [n for n in z.namelist() if n.endswith(".dist-info/METADATA")]
        return re.search(r"^Version: (\S+)$", z.read(name).decode(), flags=re.MULTILINE).group(1)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel built from a copy of the tree (the top-level files and the packages).

    A copy, not the checkout: setuptools builds in place and would write ``build/`` there, and
    the modules of an earlier build left in ``build/lib`` go into the next wheel, which would hide
    a sub-package that packaging drops.
    """
    _check_build_backend()
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    for path in ROOT.iterdir():
        if path.is_file():
            shutil.copy2(path, src / path.name)
    for package in PACKAGES:
        ignore = shutil.ignore_patterns("__pycache__", "*.py[co]")
        shutil.copytree(ROOT / package, src / package, ignore=ignore)
    out = tmp / "dist"
    res = subprocess.run(
        # --no-index: a local build needs nothing from an index (and a bare name would be fetched)
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-index", "--no-deps", "--no-build-isolation",
         "-w", str(out), str(src)],
        capture_output=True, text=True, cwd=tmp, env=_clean_env(),
    )  # fmt: skip
    assert res.returncode == 0, res.stdout + res.stderr
    (built,) = out.glob("*.whl")
    return built


def test_wheel_holds_every_module_and_the_package_data(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    expected = _source_files()
    assert {f for f in expected if f.endswith(".py")} >= {f"{p}/__init__.py" for p in PACKAGES}
    assert set(PACKAGE_DATA) <= expected, "the package data pyproject.toml declares is missing from the tree"
    missing = sorted(expected - names)
    assert not missing, f"the wheel leaves out {len(missing)} of {len(expected)} source files: {missing}"
    # slam.__version__ (the version of a source tree that is not installed) follows pyproject.toml
    source_version = re.search(r'^__version__ = "([^"]+)"', (ROOT / "slam/__init__.py").read_text(), re.M)
    assert source_version and source_version.group(1) == _wheel_version(wheel)


@pytest.fixture(scope="module")
def installed(wheel, tmp_path_factory) -> Path:
    """A fresh virtual environment with the wheel installed in it (not editable), and this
    environment's site-packages behind it for the dependencies.

    The dependencies' directory is added by a ``.pth`` line, so the ``.pth`` files in it (among
    them the editable install's finder, which would put the checkout back) are not run.
    """
    env_dir = tmp_path_factory.mktemp("venv") / "env"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(env_dir)], check=True)
    python = env_dir / "bin" / "python"
    res = subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(python), "install", "-q", "--no-index", "--no-deps",
         str(wheel)],
        capture_output=True, text=True, env=_clean_env(),
    )  # fmt: skip
    assert res.returncode == 0, res.stdout + res.stderr
    target = Path(
        subprocess.run(
            [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
            capture_output=True, text=True, check=True, env=_clean_env(),
        ).stdout.strip()
    )  # fmt: skip
    deps = dict.fromkeys([*site.getsitepackages(), sysconfig.get_paths()["purelib"]])
    deps = [d for d in deps if Path(d).is_dir() and Path(d).resolve() != target.resolve()]
    (target / "_salient_slam_test_deps.pth").write_text("".join(f"{d}\n" for d in deps))
    return env_dir


@pytest.mark.slow
def test_installed_wheel_runs_outside_the_checkout(installed, wheel, tmp_path):
    work = tmp_path / "work"
    work.mkdir()
    assert not work.resolve().is_relative_to(ROOT)
    bin_dir = installed / "bin"

    def run(program, *args):
        return subprocess.run(
            [str(bin_dir / program), *args], capture_output=True, text=True, cwd=work, env=_clean_env()
        )

    # isolation: the packages import from the fresh environment, the checkout is nowhere
    probe = (
        "import importlib.metadata as md, json, sys, slam, landmarks, geometry\n"
        "print(json.dumps({'files': [m.__file__ for m in (slam, landmarks, geometry)], 'path': sys.path,\n"
        "    'editable': [m for m in sys.modules if '__editable__' in m],\n"
        "    'dist': str(md.distribution('salient-slam').locate_file(''))}))"
    )
    res = run("python", "-c", probe)
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout)
    site_dir = Path(info["dist"]).resolve()
    assert site_dir.is_relative_to(installed.resolve())
    for file in info["files"]:
        assert Path(file).resolve().is_relative_to(site_dir), file
    assert not info["editable"], info["editable"]
    # no other entry of the path holds one of the packages (the checkout, an editable install's)
    others = [p for p in info["path"] if Path(p or ".").resolve() != site_dir]
    shadowed = [f"{p}: {pkg}" for p in others for pkg in PACKAGES if (Path(p or ".") / pkg).exists()]
    assert not shadowed, shadowed

    res = run("slam", "--help")
    assert res.returncode == 0, res.stderr
    assert "run" in res.stdout and "inspect" in res.stdout

    res = run("slam", "--version")
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == f"slam {_wheel_version(wheel)}"

    res = run("slam", "run", SMALL_RUN, "--out", "map.db", "--json")
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert summary["frames"] > 0 and summary["keyframes"] > 0
    assert (work / "map.db").stat().st_size > 0


def test_version_is_the_package_metadata_version():
    res = subprocess.run([sys.executable, "-m", "slam.cli", "--version"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == f"slam {metadata_version('salient-slam')}"
