"""Shared fixtures: a Python Zenoh router on a free loopback port, a client session of it,
service subprocesses that are always stopped, the emulator measuring a real capture, and two
boards in network namespaces. What they are built from lives in :mod:`tests.support`.

Every test under tests/system is marked ``system`` (``./dev test --fast`` leaves them out)."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path

import pytest
import zenoh

from common.router import free_port
from scanner_service.emulator import DeviceConfig, Emulator
from tests.support.browser import BROWSER, Browser
from tests.support.netns import Boards, NetnsUnavailable
from tests.support.services import FIXTURES, ROOT, CaptureWorld, Router, Service
from tests.support.sync import late_sample, matched_publisher

# Test files import these from here too (older spellings of tests.support's names).
__all__ = [
    "FIXTURES",
    "ROOT",
    "CaptureWorld",
    "Router",
    "Service",
    "free_port",
    "late_sample",
    "matched_publisher",
]

SYSTEM = Path(__file__).resolve().parent / "system"
# The slowest tests, over ~10 s each on two cores (pytest --durations): `-m "not slow"` leaves
# them out. By file and name, any parameters.
SLOW = {
    "test_soak.py::test_short_soak_accounts_for_every_scan",
    "test_link.py::test_a_grid_crosses_in_a_few_kilobytes_and_no_ros_copy_is_made_unasked",
    "test_browser.py::test_headless_chromium_shows_the_live_map",
    "test_browser.py::test_after_each_hostile_grid_a_good_one_is_drawn_at_once",
    "test_foxglove.py::test_a_foxglove_client_gets_the_grid_scan_and_frames",
    "test_record.py::test_record_under_a_flood_of_large_grids_stays_bounded_and_says_what_it_dropped",
    "test_record.py::test_mcap_ros2_decodes_it_too",
    "test_first_hour.py::test_the_tools_find_the_demo_with_no_flags_and_nothing_leaves_loopback",
    # the two longest property tests of the unit tier (8-16 s): `./dev test --fast` leaves them
    # to the full run, which runs them as ever
    "test_fusion.py::test_fused_grid_is_the_priority_union_of_the_exact_single_scanner_grids",
    "test_grid_properties.py::test_kernel_equals_exact_reference",
}


# The modules that take longest (over ~20 s of a worker's time each here), started first on
# parallel workers (./dev test keeps each module on one worker): started last, one of them
# would run on alone after the others had finished.
LONG = (
    "test_cli_messages.py",
    "test_grid_properties.py",
    "test_record.py",
    "test_browser.py",
    "test_drive_system.py",
    "test_foxglove.py",
    "test_soak.py",
    "test_mapper_service.py",
    "test_mapper_cost.py",
    "test_security.py",
    "test_scanner_service.py",
    "test_models.py",
    "test_foxglove_hostile.py",
    "test_multi_scanner.py",
    "test_link.py",
    "test_demo.py",
    "test_fusion.py",
)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Everything under tests/system is a system test (subprocesses, sessions, sockets, ptys);
    the tests in :data:`SLOW` are slow too. The :data:`LONG` modules come first, in that
    order, the rest as collected."""
    for item in items:
        if item.path.is_relative_to(SYSTEM):
            item.add_marker(pytest.mark.system)
        if f"{item.path.name}::{item.name.split('[')[0]}" in SLOW:
            item.add_marker(pytest.mark.slow)
    rank = {name: i for i, name in enumerate(LONG)}
    items.sort(key=lambda item: rank.get(item.path.name, len(LONG)))  # (a stable sort)


@pytest.fixture
def boards() -> Iterator[Boards]:
    """Two boards: network namespaces joined by a veth pair, always deleted (root only)."""
    try:
        b = Boards.make()
    except NetnsUnavailable as e:
        pytest.skip(str(e))
    try:
        yield b
    finally:
        left = b.delete()
        assert not left, f"namespaces left behind: {left}"


@pytest.fixture
def capture_emu(tmp_path: Path) -> Iterator[Emulator]:
    """The emulator at 20 Hz, measuring the real capture (:class:`CaptureWorld`)."""
    e = Emulator(DeviceConfig(world=CaptureWorld(), period=0.05), link=tmp_path / "hokuyo")
    e.start()
    try:
        yield e
    finally:
        e.stop()


@pytest.fixture
def router() -> Iterator[Router]:
    yield from Router.opened()


@pytest.fixture
def zsession(router: Router) -> Iterator[zenoh.Session]:
    s = router.client()
    try:
        yield s
    finally:
        s.close()


@pytest.fixture
def spawn() -> Iterator[type[Service]]:
    """Start services with ``spawn(["-m", "pkg", ...])``; all are stopped after the test."""
    started: list[Service] = []

    class _Tracked(Service):
        def __init__(self, args: Sequence[str], env: dict[str, str] | None = None) -> None:
            super().__init__(args, env)
            started.append(self)

    yield _Tracked
    for s in started:
        s.stop()


@pytest.fixture(scope="module")
def browser(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Browser]:
    """One headless Chromium for the module's tests, each opening its own page (skips where
    there is none)."""
    if BROWSER is None:
        pytest.skip("no chromium binary found")
    b = Browser(tmp_path_factory.mktemp("chromium") / "profile")
    try:
        yield b
    finally:
        b.close()
