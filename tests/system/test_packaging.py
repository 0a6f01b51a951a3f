"""What ships: the sdist and the wheel hold the four packages (with the viewer's page and the
memory's compiled kernel), the commands and the Apache-2.0 LICENSE that pyproject declares,
and nothing repository-only (tests, benchmarks, examples, docs, deployment files). Built here
with the installed build backend (no isolation, so no download)."""

from __future__ import annotations

import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

import pytest

from tests.conftest import ROOT
from tests.support.uncovered import uncovered_env

PACKAGES = ("common", "scanner_service", "mapper_service", "localmap")
REPO_ONLY = ("tests/", "bench/", "examples/", "docs/", "config/", "deploy/", "compose.yaml")


@pytest.fixture(scope="module")
def dist(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("dist")
    work = tmp_path_factory.mktemp("src")
    # Build from a copy of what git tracks, so a dirty tree or a .venv cannot leak in.
    tracked = subprocess.run(
        ["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True
    ).stdout.split(b"\0")
    for name in filter(None, tracked):
        src, dst = ROOT / name.decode(), work / name.decode()
        if src.is_file():
            dst.parent.mkdir(parents=True, exist_ok=True)
            dst.write_bytes(src.read_bytes())
    p = subprocess.run(
        [sys.executable, "-m", "build", "--no-isolation", "--outdir", str(out), str(work)],
        env=uncovered_env(),  # setuptools at work, none of the product
        capture_output=True,
        text=True,
        check=False,
        timeout=300,
    )
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    return out


def test_the_sdist_ships_the_packages_and_no_repository_only_files(dist: Path) -> None:
    (sdist,) = dist.glob("*.tar.gz")
    with tarfile.open(sdist) as t:
        names = [n.split("/", 1)[1] for n in t.getnames() if "/" in n]
    for pkg in PACKAGES:
        assert any(n.startswith(f"{pkg}/") for n in names), pkg
    assert "LICENSE" in names and "pyproject.toml" in names
    assert "localmap/viewer/static/viewer.js" in names
    # the memory's compiled kernel builds from the sdist: its source, its stub and setup.py
    assert "mapper_service/_memory_kernel.c" in names and "setup.py" in names
    assert "mapper_service/_memory_kernel.pyi" in names
    leaked = [n for n in names if n.startswith(REPO_ONLY)]
    assert not leaked, leaked[:10]


def test_the_wheel_carries_the_commands_and_the_license(dist: Path) -> None:
    (wheel,) = dist.glob("*.whl")
    with zipfile.ZipFile(wheel) as z:
        names = z.namelist()
        meta = next(n for n in names if n.endswith(".dist-info/METADATA"))
        metadata = z.read(meta).decode()
        entry = z.read(next(n for n in names if n.endswith("entry_points.txt"))).decode()
        license_text = z.read(next(n for n in names if n.endswith("licenses/LICENSE"))).decode()
    assert "License-Expression: Apache-2.0" in metadata
    assert "Apache License" in license_text and "Version 2.0, January 2004" in license_text
    for cmd in ("localmap", "localmap-scanner", "localmap-mapper", "localmap-emulator"):
        assert f"{cmd} =" in entry
    assert "localmap/viewer/static/index.html" in names
    # the memory's kernel, compiled for this machine (the C compiler is there), with its stub
    assert any(n.startswith("mapper_service/_memory_kernel.") and n.endswith(".so") for n in names)
    assert "mapper_service/_memory_kernel.pyi" in names
    assert not [n for n in names if n.startswith(REPO_ONLY)]
