"""The Node.js example (examples/node) decodes every golden vector exactly (the scan with and
without intensities and echoes, the grid): BigInt stamps, unaligned float32/uint16 bins,
pooled Buffers. Skips where node or @msgpack/msgpack is absent; .ci/run installs the package
with npm ci."""

from __future__ import annotations

import json
import shutil
import subprocess

import pytest

from tests.support.services import ROOT

EXAMPLE = ROOT / "examples" / "node"


def test_node_example_checks_every_golden_vector() -> None:
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed")
    if not (EXAMPLE / "node_modules" / "@msgpack" / "msgpack" / "package.json").is_file():
        pytest.skip("@msgpack/msgpack is not installed: run `npm ci` in examples/node")
    out = subprocess.run(
        [node, "check_golden.mjs"],
        cwd=EXAMPLE,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    lines = out.stdout.splitlines()
    assert lines == [
        "scan_v1: ok, seq 42, stamp_ns 1765000000123456789, 8 beams",
        "scan_v1_intensity: ok, seq 42, stamp_ns 1765000000123456789, 8 beams",
        "scan_v1_echoes: ok, seq 42, stamp_ns 1765000000123456789, 8 beams",
        "grid_v1: ok, seq 7, stamp_ns 1765000000123456789, 4 x 3 cells",
    ], out.stdout + out.stderr


def test_the_golden_stamp_is_the_one_the_node_example_prints() -> None:
    """The expected line above is the golden vector's, not a copy of the script's output."""
    for name in ("scan_v1", "scan_v1_intensity", "scan_v1_echoes", "grid_v1"):
        golden = json.loads((ROOT / "tests" / "data" / f"{name}.json").read_text())
        assert golden["stamp_ns"] == 1765000000123456789
        assert golden["stamp_ns"] > 2**53  # the point of the BigInt pitfall


def test_the_lockfile_names_no_registry() -> None:
    lock = (EXAMPLE / "package-lock.json").read_text()
    assert "resolved" not in lock
    assert "http" not in lock
    assert "registry" not in lock
    deps = json.loads(lock)["packages"]
    assert set(deps) == {"", "node_modules/@msgpack/msgpack"}
    assert deps["node_modules/@msgpack/msgpack"]["integrity"].startswith("sha512-")
