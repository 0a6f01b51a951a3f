"""Several scanners on a recording: ``localmap record`` keeps each named scanner's scans on its
own topic (``/scan/front``, ``/scan/rear``, listed in the rosbag2 metadata), and ``localmap
replay`` puts each back under its own key, so a fusing mapper runs on the recording."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

from common.keys import Keys
from common.messages import decode_scan
from localmap.record.bag import SCAN_TOPIC, read_bag
from scanner_service.emulator import DeviceConfig, Emulator
from tests.conftest import Router, Service
from tests.support.samples import Samples, with_encoding

NAMES = ("front", "rear")


@pytest.fixture
def two_scanners(tmp_path: Path, router: Router, spawn: type[Service]) -> Iterator[None]:
    emulators = [Emulator(DeviceConfig(period=0.05), link=tmp_path / n).start() for n in NAMES]
    try:
        for name, e in zip(NAMES, emulators, strict=True):
            args = ["--port", str(e.link), "--name", name, *router.client_args]
            spawn(["-m", "scanner_service", *args]).wait_for("scanner ready")
        yield
    finally:
        for e in emulators:
            e.stop()


def test_named_scans_are_recorded_on_their_own_topics_and_replayed_under_their_keys(
    tmp_path: Path, router: Router, spawn: type[Service], two_scanners: None
) -> None:
    out = tmp_path / "two.mcap"
    rec = spawn(["-m", "localmap.record", str(out), *router.client_args])
    rec.wait_for(r"localmap/scan/\*, ")
    enough = r"(?:[2-9]\d|\d{3,})"  # 20 or more
    rec.wait_for(rf"recording: .*{enough} on /scan/front, {enough} on /scan/rear")
    assert rec.stop() == 0
    summary = rec.wait_for(r"wrote \S+: (\d+) scans, (\d+) on /scan/front, (\d+) on /scan/rear")
    front, rear = int(summary[2]), int(summary[3])
    assert int(summary[1]) == 0  # no unnamed scanner ran

    with out.open("rb") as f:
        topics = [m.topic for m in read_bag(f)]
    assert topics.count(f"{SCAN_TOPIC}/front") == front and topics.count("/scan/rear") == rear
    meta = _metadata(out)
    listed = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    assert listed["/scan/front"]["message_count"] == front
    assert listed["/scan/rear"]["topic_metadata"]["type"] == "sensor_msgs/msg/LaserScan"

    session = router.client()
    try:
        keys = Keys("again")
        taps = {n: Samples(session, keys.scan_of(n), with_encoding) for n in NAMES}
        args = [str(out), "--prefix", "again", "--rate", "4", *router.client_args]
        player = spawn(["-m", "localmap.replay", *args])
        assert player.wait(60) == 0, player.output()
        assert player.wait_for(r"replayed (\d+) scans")[1] == str(front + rear)
        taps["front"].wait_count(front)
        taps["rear"].wait_count(rear)
        seqs = [decode_scan(p).seq for p, _ in taps["rear"].values()]
        assert seqs == list(range(rear))  # each scanner counts its own, as live
    finally:
        session.close()


def _metadata(path: Path) -> dict[str, Any]:
    from mcap.reader import make_reader

    with path.open("rb") as f:
        for record in make_reader(f).iter_metadata():
            if record.name == "rosbag2":
                text = record.metadata["serialized_metadata"]
                doc = yaml.safe_load(text)["rosbag2_bagfile_information"]
                assert isinstance(doc, dict)
                return doc
    pytest.fail("no rosbag2 metadata record")
    raise AssertionError
