"""The mapper's start, as a user runs it: the first scan is answered from the traced path while
its table is built in a child process (the status's counters say so: no child failed, so the
table came from one), its temporaries are taken from a heap that keeps freed pages (the first
scans do not fault them in again), and a mapper with ROS 2 output off never imports the ROS 2
modules."""

from __future__ import annotations

import subprocess
import sys
from typing import Any

import pytest
import zenoh

from tests.support.rig import Rig, make_scan
from tests.support.services import ROOT


def test_the_first_scan_is_traced_while_its_table_is_built(
    spawn: Any, router: Any, zsession: zenoh.Session
) -> None:
    r = Rig(spawn, router, zsession, "--stale-timeout", "30", "--status-every", "0.2")
    assert r.send_scan(make_scan(1)).scan_seq == 1
    s = r.wait_status(lambda s: s.fields["scans_in"] == 1).fields
    assert s["traced"] == 1  # answered without waiting for its table
    s = r.wait_status(lambda s: s.fields["tables_built"] == 1).fields
    assert s["table_child_failures"] == 0
    r.send_scan(make_scan(2))
    s = r.wait_status(lambda s: s.fields["scans_in"] == 2).fields
    assert s["traced"] == 1 and s["tables_built"] == 1  # the second used the table


# A URG-04LX-shaped scan traced twice (as the first scans are, while their table is built): the
# page faults of the second time.
_TRACE_TWICE = """
import resource, sys
import numpy as np
from mapper_service import heap
from mapper_service.grid import GridSpec
from mapper_service.grid.traversal import traced_grid
if sys.argv[1] == "kept":
    heap.keep_freed()
spec = GridSpec()
angles = np.linspace(-2.09, 2.09, 682, dtype=np.float32)
ranges = np.full(682, 4.0, dtype=np.float32)
traced_grid(ranges, angles, spec, limits=(0.02, 5.6, 5.6))
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
traced_grid(ranges, angles, spec, limits=(0.02, 5.6, 5.6))
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def test_a_traced_scan_reuses_the_pages_the_last_one_freed() -> None:
    """With the mapper's heap settings (heap.keep_freed, before its warm-up) a second traced
    scan faults in no new page; with glibc's defaults it faults in its megabytes of temporaries
    again (here ~2,700 pages: ~7 ms of each of the first scans after start)."""
    if not sys.platform.startswith("linux"):
        pytest.skip("glibc's heap (mallopt) is Linux's")

    def second_faults(mode: str) -> int:
        p = subprocess.run(
            [sys.executable, "-c", _TRACE_TWICE, mode],
            capture_output=True, text=True, cwd=ROOT, timeout=60, check=True,
        )  # fmt: skip
        return int(p.stdout.strip())

    assert second_faults("default") > 1000  # (the cost exists here)
    assert second_faults("kept") < 50


# The modules a service must not load for outputs it was not asked for.
ROS2_MODULES = {
    "common.ros2.cdr",
    "common.ros2.conversions",
    "common.ros2.copies",
    "common.ros2.messages",
    "common.ros2.output",
    "common.ros2.rmw_zenoh",
    "common.ros2.typehash",
}  # (not hashlib, which the ROS 2 copy once needed: coverage's own subprocess hook loads it)
NEVER = {"websockets", "mcap", "cryptography", "localmap"}

# Runs a service's main; once it logs that it is ready, prints the modules it has loaded and
# stops it as SIGINT would.
_PROBE = """
import logging, os, signal, sys
from {module}.__main__ import main

class Ready(logging.Handler):
    def emit(self, record):
        if " ready" in record.getMessage():
            print("MODULES", " ".join(sorted(sys.modules)), flush=True)
            os.kill(os.getpid(), signal.SIGINT)

logging.getLogger("{module}").addHandler(Ready())
sys.exit(main(sys.argv[1:]))
"""


def _loaded(module: str, *args: str) -> set[str]:
    out = subprocess.run(
        [sys.executable, "-c", _PROBE.format(module=module), *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    line = next((t for t in out.stdout.splitlines() if t.startswith("MODULES ")), None)
    assert line is not None, out.stderr
    return set(line.split()[1:])


def _top(modules: set[str]) -> set[str]:
    return {m.split(".")[0] for m in modules}


@pytest.mark.parametrize(
    ("module", "args"),
    [("mapper_service", ()), ("scanner_service", ("--port", "/dev/localmap-none"))],
)
def test_a_service_with_ros2_off_loads_no_ros2_module(
    router: Any, module: str, args: tuple[str, ...]
) -> None:
    flags = (*router.client_args, "--prefix", f"modules{module}", *args)
    off = _loaded(module, *flags, "--no-ros2")
    assert not off & ROS2_MODULES, sorted(off & ROS2_MODULES)
    assert not _top(off) & NEVER
    on = _loaded(module, *flags)  # the default: the bridge's CDR copy
    assert {"common.ros2.cdr", "common.ros2.output"} <= on
    assert not _top(on) & NEVER
