"""The lock files agree with pyproject.toml: what a clean clone installs is what was declared.

`./dev` installs requirements.lock (the demo) or requirements-test.lock (the tests) by hash with
no resolving of its own, so a requirement added to pyproject.toml without `./dev lock` would go
missing on a fresh machine, a pin outside a declared range would install a version nobody asked
for, and a dependency removed from pyproject.toml would still be installed. Each is checked here,
offline, from the files alone.
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[2]
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
NAME = canonicalize_name(PROJECT["project"]["name"])


@dataclass
class Pin:
    """One locked package: its version, its marker and what uv says it is there for."""

    version: Version
    marker: str
    hashes: int
    via: list[str] = field(default_factory=list)


PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;\\]+)\s*(?:;\s*([^\\]*?))?\s*\\?$")
VIA = re.compile(r"^\s*#\s+(?:via\s+)?(\S.*)$")


def read_lock(path: Path) -> dict[str, Pin]:
    """uv's requirements format: `name==version ; marker \\`, its hashes, then `# via` lines."""
    pins: dict[str, Pin] = {}
    current: Pin | None = None
    for line in path.read_text().splitlines():
        if m := re.match(
            r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;\\]+)\s*(?:;\s*([^\\]*?))?\s*\\?$", line
        ):
            current = Pin(Version(m[2]), (m[3] or "").strip(), 0)
            pins[canonicalize_name(m[1])] = current
        elif current is not None and line.strip().startswith("--hash=sha256:"):
            current.hashes += 1
        elif current is not None and (v := VIA.match(line)) and v[1] != "via":
            current.via.append(v[1].strip())
    return pins


DEMO = read_lock(ROOT / "requirements.lock")
TEST = read_lock(ROOT / "requirements-test.lock")


def declared(extras: set[str]) -> list[Requirement]:
    """The project's requirements with these extras, self-references (`localmap[x]`) expanded."""
    reqs = [Requirement(r) for r in PROJECT["project"]["dependencies"]]
    seen: set[str] = set()
    todo = list(extras)
    while todo:
        extra = todo.pop()
        if extra in seen:
            continue
        seen.add(extra)
        for text in PROJECT["project"]["optional-dependencies"][extra]:
            req = Requirement(text)
            if canonicalize_name(req.name) == NAME:
                todo.extend(req.extras)
            else:
                reqs.append(req)
    return reqs


BUILD = [Requirement(r) for r in PROJECT["build-system"]["requires"]]
FOR_DEMO = declared(set()) + BUILD
FOR_TESTS = declared({"test"}) + BUILD


ENVIRONMENT = {k: str(v) for k, v in default_environment().items()}


def applies(req: Requirement) -> bool:
    """Whether a requirement's marker holds on the machine the lock was made for (any here)."""
    return req.marker is None or req.marker.evaluate(ENVIRONMENT)


@pytest.mark.parametrize(
    ("lock", "reqs"), [(DEMO, FOR_DEMO), (TEST, FOR_TESTS)], ids=["demo", "test"]
)
def test_every_declared_requirement_is_locked_within_its_range(
    lock: dict[str, Pin], reqs: list[Requirement]
) -> None:
    for req in filter(applies, reqs):
        pin = lock.get(canonicalize_name(req.name))
        assert pin is not None, f"{req} is declared but not locked: run ./dev lock"
        assert req.specifier.contains(pin.version, prereleases=True), (
            f"{req.name} is locked at {pin.version}, outside the declared {req.specifier}: "
            "run ./dev lock"
        )


@pytest.mark.parametrize(
    ("lock", "reqs"), [(DEMO, FOR_DEMO), (TEST, FOR_TESTS)], ids=["demo", "test"]
)
def test_every_pin_the_project_asked_for_is_still_declared(
    lock: dict[str, Pin], reqs: list[Requirement]
) -> None:
    names = {canonicalize_name(r.name) for r in reqs}
    direct = [n for n, pin in lock.items() if any(v.startswith(f"{NAME} (") for v in pin.via)]
    assert direct, "no pin says it is there for the project: is this uv's format?"
    stale = sorted(set(direct) - names)
    assert not stale, f"locked for the project but no longer declared: {stale}: run ./dev lock"


def test_every_pin_carries_a_hash() -> None:
    for name, pin in {**DEMO, **TEST}.items():
        assert pin.hashes, f"{name}=={pin.version} has no hash: pip --require-hashes refuses it"


def test_the_demo_installs_the_tests_versions() -> None:
    """The demo's lock is a subset of the tests', so the tests run what the demo runs."""
    for name, pin in DEMO.items():
        assert name in TEST, f"{name} is in the demo's lock only"
        assert TEST[name].version == pin.version, (
            f"{name}: the demo locks {pin.version}, the tests {TEST[name].version}"
        )


def test_the_reader_sees_the_whole_lock_and_one_version_of_each_package() -> None:
    """Every `name==` line is read (a format change would otherwise pass the checks above), and
    no package is locked twice: `./dev lock` asks uv for the fewest versions, so every platform
    installs the one version the tests ran."""
    for path, pins in ((ROOT / "requirements.lock", DEMO), (ROOT / "requirements-test.lock", TEST)):
        lines = [ln for ln in path.read_text().splitlines() if re.match(r"^[A-Za-z0-9]", ln)]
        assert len(lines) == len(pins) > 0, f"{path.name}: a package locked twice, or unread"
