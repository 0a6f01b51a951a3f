"""The costmap through ``localmap record`` and ``localmap replay --grids``: a mapper with
``--inflation-radius`` maps the mixed-pixel stand-in's scans, the recorder writes its costmaps
on ``/local_costmap`` (an OccupancyGrid that rosbags reads), and the replay puts them back as
Grid v1 on ``<prefix>/costmap`` (nav2's values, the seq of the grid of the same stamp) and as
the recorded CDR on ``local_costmap``. Waits are on log lines, samples and process exits."""

from __future__ import annotations

import signal
from pathlib import Path
from typing import Any

import numpy as np
import zenoh
from rosbags.typesys import Stores, get_typestore

from common.keys import Keys
from common.messages import COSTMAP_VALUES, Grid, Scan, decode_grid, encode_scan
from common.ros2.messages import OCCUPANCY_GRID
from localmap.record.bag import COSTMAP_TOPIC, GRID_TOPIC, read_bag
from tests.conftest import Router, Service, matched_publisher
from tests.support.samples import Samples, raw, with_encoding
from tests.system.test_mapper_costmap import ARGS, _scan, of_scan

TS = get_typestore(Stores.ROS2_JAZZY)
SCANS = 12


def _feed(session: zenoh.Session, keys: Keys, costmaps: Samples[bytes]) -> int:
    """Scans until a costmap comes (the mapper makes one only once it sees a listener), then
    the rest; the seq of the last scan sent."""
    pub = matched_publisher(session, keys.scan, zenoh.Encoding(Scan.ENCODING))
    seq = 0
    while seq < 50:
        seq += 1
        pub.put(encode_scan(_scan(seq)))
        if costmaps.lookup(of_scan(seq), 1.0) is not None:
            break
    # Every costmap comes: a grid's burst (grid, costmap, their ROS 2 copies) fits the link's
    # queue of 16 batches (the one costmap once missing here was Zenoh's default of 2:
    # bench_links_first_second.py), and what is recorded is then replayed exactly.
    missing = []
    for more in range(seq + 1, seq + SCANS):
        pub.put(encode_scan(_scan(more)))
        if costmaps.lookup(of_scan(more), 10) is None:
            missing.append(more)
    assert not missing, f"costmaps of scans {missing} never came"
    return seq + SCANS - 1


def test_costmaps_are_recorded_and_replayed(
    router: Router, zsession: zenoh.Session, spawn: type[Service], tmp_path: Path
) -> None:
    keys = Keys("rec")
    live = Samples(zsession, keys.costmap, raw)
    # scans go out as fast as their costmaps come back: above the default rate ceiling
    rig = ["--prefix", "rec", "--max-scan-rate", "0", *ARGS]
    mapper = spawn(["-m", "mapper_service", *router.client_args, *rig])
    mapper.wait_for("mapper ready")
    out = tmp_path / "costmap.mcap"
    rec = spawn(["-m", "localmap.record", str(out), "--prefix", "rec", *router.client_args])
    rec.wait_for(r"^recording rec/scan")
    last = _feed(zsession, keys, live)
    # the recorder has written the costmaps we saw (its progress line says so), then Ctrl-C
    at_least = "|".join(str(k) for k in range(SCANS - 1, 100))
    rec.wait_for(rf"recording: .* grids, (?:{at_least}|\d{{3,}}) costmaps", timeout=30)
    assert rec.stop(signal.SIGINT) == 0
    assert rec.wait_for(r"wrote .*: \d+ scans, (\d+) grids, (\d+) costmaps").group(2) != "0"
    mapper.stop()

    with out.open("rb") as f:
        costmaps = list(read_bag(f, {COSTMAP_TOPIC}))
    with out.open("rb") as f:
        grids = list(read_bag(f, {GRID_TOPIC}))
    assert len(costmaps) >= SCANS - 1 and costmaps[0].type_name == OCCUPANCY_GRID
    ros: Any = TS.deserialize_cdr(costmaps[-1].data, OCCUPANCY_GRID)  # an independent reader
    assert (ros.info.width, ros.info.height) == (300, 300)
    assert (np.asarray(ros.data) == 100).sum() > 100 and (np.asarray(ros.data) == 99).any()

    replayed = Samples(zsession, "again/costmap", with_encoding)
    replayed_grids = Samples(zsession, "again/grid", with_encoding)
    cdr = Samples(zsession, "local_costmap", with_encoding)
    args = [str(out), "--prefix", "again", "--grids", "--rate", "4", "--ros2"]
    player = spawn(["-m", "localmap.replay", *args, *router.client_args])
    player.wait_for(r"replay ready: .* again/costmap, .*local_costmap")
    assert player.proc is not None and player.proc.wait(30) == 0
    assert player.wait_for(r"replayed \d+ scans, \d+ grids, (\d+) costmaps").group(1) == str(
        len(costmaps)
    )
    replayed.wait_count(len(costmaps))
    cdr.wait_count(len(costmaps))
    replayed_grids.wait_count(len(grids))
    assert [p for p, _ in cdr.values()] == [m.data for m in costmaps]  # as recorded
    seq_of = {g.stamp_ns: g.seq for g in (decode_grid(p) for p, _ in replayed_grids.values())}
    for (payload, enc), m in zip(replayed.values(), costmaps, strict=True):
        g: Grid = decode_grid(payload)
        original: Any = TS.deserialize_cdr(m.data, OCCUPANCY_GRID)
        assert enc == Grid.ENCODING and g.values == COSTMAP_VALUES
        np.testing.assert_array_equal(g.data, np.asarray(original.data, np.int8))
        assert g.seq == seq_of[g.stamp_ns]  # paired with the grid of its stamp, as live
    assert last >= SCANS
