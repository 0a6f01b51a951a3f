"""Intensities through a recording: a UTM-30LX streaming ``--intensity``, ``localmap record``
for a few seconds, the MCAP read back with rosbags (each LaserScan's intensities are the live
Scan v1's, value for value), and ``localmap replay`` putting them back into Scan v1. Every
wait is on a log line, a sample or a process exit; every process is stopped."""

from __future__ import annotations

import signal
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from common.messages import decode_scan
from localmap.record.bag import SCAN_TOPIC
from scanner_service.emulator import DeviceConfig, Emulator
from tests.conftest import Router, Service
from tests.ros2_support import check_laser_scan
from tests.support.samples import Samples, raw

TS = get_typestore(Stores.ROS2_JAZZY)
SUMMARY = r"wrote .*: (\d+) scans"


def test_intensities_are_recorded_and_replayed_value_for_value(tmp_path: Path) -> None:
    router = Router()
    session = router.client()
    procs: list[Service] = []
    out = tmp_path / "utm.mcap"
    try:
        with Emulator(DeviceConfig(model="UTM-30LX", period=0.05), link=tmp_path / "utm") as emu:
            live = Samples(session, "localmap/scan", raw)
            scanner = ["-m", "scanner_service", "--port", str(emu.link), "--intensity"]
            procs.append(Service([*scanner, *router.client_args]))
            procs[-1].wait_for("scanner ready")
            rec = Service(["-m", "localmap.record", str(out), *router.client_args])
            procs.append(rec)
            rec.wait_for(r"^recording localmap/scan")
            # ten scans in the file at least, by its own progress line (the subscriber here
            # counted scans from before the recorder was listening)
            rec.wait_for(r"recording: (?:[1-9]\d|\d{3,}) scans", timeout=30)
            assert rec.stop(signal.SIGINT) == 0, rec.lines
            recorded = int(rec.wait_for(SUMMARY).group(1))
            procs[0].stop()
        scans = {s.stamp_ns: s for s in (decode_scan(p) for p in live.values())}
        seen = 0
        with AnyReader([out], default_typestore=TS) as reader:
            for conn, _, data in reader.messages():
                if conn.topic != SCAN_TOPIC:
                    continue
                msg: Any = reader.deserialize(data, conn.msgtype)
                stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                check_laser_scan(msg, scans[stamp])  # intensities value for value
                assert msg.intensities.size == 1081 and msg.intensities.max() > 0
                seen += 1
        assert seen == recorded >= 10

        replayed = Samples(session, "r/scan", raw)
        replay = ["-m", "localmap.replay", str(out), "--prefix", "r", "--rate", "4"]
        player = Service([*replay, *router.client_args])
        procs.append(player)
        assert player.proc is not None and player.proc.wait(30) == 0
        for s in (decode_scan(p) for p in replayed.wait_count(recorded, timeout=15)):
            np.testing.assert_array_equal(s.intensities, scans[s.stamp_ns].intensities)
            np.testing.assert_array_equal(s.ranges, scans[s.stamp_ns].ranges)
    finally:
        for p in procs:
            p.stop()
        session.close()
        router.close()
