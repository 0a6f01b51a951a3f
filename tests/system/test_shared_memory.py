"""Behind somebody else's router: a router with Zenoh's stock configuration (shared memory on)
forwards the scans and grids of its clients through its shared-memory pool to every session
that accepts it. The services decline shared memory unless asked, so they map no pool of the
router's (their footprint is their own: docs/benchmarks.md, "Footprint"), and the data flows
all the same; asked (`--shared-memory`), they do map one, which shows what the check sees."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from common.keys import Keys
from common.messages import decode_grid
from common.router import free_port
from common.zenoh_setup import ZenohOptions, open_session
from scanner_service.emulator import DeviceConfig, Emulator
from tests.support.samples import Samples, decoded
from tests.support.services import Spawn, start_mapper, start_scanner


def zenoh_pools(pid: int) -> set[str]:
    """The Zenoh shared-memory segments a process has mapped (POSIX shm, `*.zenoh`)."""
    maps = Path(f"/proc/{pid}/maps").read_text().splitlines()
    return {line.split()[-1] for line in maps if line.rstrip().endswith(".zenoh")}


@pytest.fixture
def stock_router(spawn: Spawn) -> Iterator[str]:
    ep = f"tcp/127.0.0.1:{free_port()}"
    spawn(["-m", "tests.support.stock_router", ep]).wait_for("stock router ready")
    yield ep


@pytest.mark.parametrize("asked", [False, True], ids=["default", "--shared-memory"])
def test_behind_a_stock_router_the_services_map_no_pool_unless_asked(
    spawn: Spawn, stock_router: str, tmp_path: Path, asked: bool
) -> None:
    client = ["-m", "client", "-e", stock_router, "--no-multicast-scouting"]
    flags = [*client, *(["--shared-memory"] if asked else [])]
    with (
        Emulator(DeviceConfig(period=0.1, noise=False), link=tmp_path / "hokuyo") as emu,
        open_session(ZenohOptions(mode="client", connect=(stock_router,))) as session,
    ):
        grids = Samples(session, Keys().grid, decoded(decode_grid))
        mapper = start_mapper(spawn, *flags)
        assert emu.link is not None
        scanner = start_scanner(spawn, emu.link, *flags)
        # Ten grids: scans went scanner -> router -> mapper, grids mapper -> router -> here.
        got = grids.wait_count(10, timeout=30)
        assert all(g.width == g.height == 300 for g in got)
        pools = {"scanner": zenoh_pools(scanner.pid), "mapper": zenoh_pools(mapper.pid)}
    if asked:
        assert pools["mapper"], "the mapper asked for shared memory and mapped no pool"
    else:
        assert pools == {"scanner": set(), "mapper": set()}
