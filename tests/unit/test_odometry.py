"""Odometry v1 (golden vector, every kind of malformed payload), the mapper's odometry buffer
(interpolation, extrapolation, every kind of implausible sample), and Grid v1's and GridAge
v1's new parts."""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any

import msgpack
import numpy as np
import pytest

from common.grid_age import GridAge, decode_grid_age, encode_grid_age
from common.messages import MessageError, OdomPose, decode_grid, encode_grid
from common.odometry import Odometry, decode_odometry, encode_odometry
from common.pose import Pose
from common.ros2.messages import Quaternion
from common.trajectory import relative
from mapper_service.odometry import OdometryBuffer
from tests.golden import DATA, expected_odometry_json, golden_grid, golden_odometry

S = 1_000_000_000
T0 = 1_765_000_000 * S


def sample(
    t_s: float,
    x: float = 0.0,
    y: float = 0.0,
    yaw: float = 0.0,
    *,
    vx: float | None = None,
    vy: float | None = None,
    wz: float | None = None,
) -> Odometry:
    return Odometry(stamp_ns=T0 + round(t_s * S), x=x, y=y, yaw=yaw, vx=vx, vy=vy, wz=wz)


def test_odometry_golden_vector_decodes_to_documented_values() -> None:
    payload = (DATA / "odometry_v1.msgpack").read_bytes()
    want = json.loads((DATA / "odometry_v1.json").read_text())
    odom = decode_odometry(payload)
    assert set(msgpack.unpackb(payload)) == set(want)
    assert expected_odometry_json(odom) == want
    assert encode_odometry(golden_odometry()) == payload
    assert odom.has_twist


def test_odometry_twist_is_optional_and_frames_default() -> None:
    raw = {"schema": "localmap.Odometry", "version": 1, "stamp_ns": 5, "x": 1, "y": 2, "yaw": 0}
    odom = decode_odometry(msgpack.packb(raw))
    assert (odom.x, odom.y, odom.vx, odom.wz) == (1.0, 2.0, None, None)
    assert (odom.frame_id, odom.child_frame_id) == ("odom", "base_link")
    assert not odom.has_twist
    assert decode_odometry(encode_odometry(odom)) == odom


def _golden_map(**change: Any) -> bytes:
    m = msgpack.unpackb((DATA / "odometry_v1.msgpack").read_bytes())
    m.update(change)
    for k, v in change.items():
        if v is ...:
            del m[k]
    return bytes(msgpack.packb(m))


@pytest.mark.parametrize(
    ("payload", "kind"),
    [
        (b"\xc1", "not_msgpack"),
        (b"\x93\x01\x02\x03", "not_msgpack"),
        (_golden_map(schema="localmap.Scan"), "schema"),
        (_golden_map(version=2), "version"),
        (_golden_map(x=...), "missing_field"),
        (_golden_map(yaw="north"), "field_type"),
        (_golden_map(stamp_ns=1.5), "field_type"),
        (_golden_map(x=math.inf), "non_finite_pose"),
        (_golden_map(y=-math.inf), "non_finite_pose"),
        (_golden_map(yaw=math.nan), "non_finite_pose"),
        (_golden_map(wz=math.nan), "non_finite_twist"),
        (_golden_map(vx=math.inf), "non_finite_twist"),
        (_golden_map(stamp_ns=2**64 - 1), "int_range"),
        (_golden_map(frame_id=7), "field_type"),
        (_golden_map(frame_id="o" * 257), "frame_id"),  # a megabyte name was taken in
        (_golden_map(child_frame_id="b" * 257), "frame_id"),
    ],
)
def test_malformed_odometry_is_refused_by_kind(payload: bytes, kind: str) -> None:
    with pytest.raises(MessageError) as e:
        decode_odometry(payload)
    assert e.value.kind == kind


def test_grid_carries_its_odometry_pose_and_old_grids_have_none() -> None:
    plain = golden_grid()
    assert decode_grid(encode_grid(plain)).odom is None
    assert "odom" not in msgpack.unpackb(encode_grid(plain))  # unchanged bytes without it
    g = plain.__class__(**{**_fields(plain), "odom": OdomPose("odom", Pose(1.0, -2.0, 3.0))})
    back = decode_grid(encode_grid(g))
    assert back.odom == OdomPose("odom", Pose(1.0, -2.0, 3.0))
    m = msgpack.unpackb(encode_grid(g))
    m["odom"]["yaw"] = math.inf
    with pytest.raises(MessageError) as e:
        decode_grid(msgpack.packb(m))
    assert e.value.kind == "non_finite_odom"


def _fields(g: Any) -> dict[str, Any]:
    return {k: getattr(g, k) for k in g.__dataclass_fields__}


def test_grid_age_round_trip_and_refusals() -> None:
    age = np.array([0, 0xFFFF, 12, 500, 0, 0], dtype=np.uint16)
    a = GridAge(seq=3, stamp_ns=T0, width=3, height=2, unit_s=0.01, age=age)
    back = decode_grid_age(encode_grid_age(a))
    assert back.age.tolist() == age.tolist() and (back.width, back.unit_s) == (3, 0.01)
    assert back.remembered().tolist() == [False, False, True, True, False, False]
    m = msgpack.unpackb(encode_grid_age(a))
    for change, kind in (
        ({"age": b"\x00" * 5}, "array_size"),
        ({"age": b"\x00" * 10}, "array_size"),
        ({"width": 0}, "field_value"),
        ({"unit_s": 0.0}, "field_value"),
    ):
        with pytest.raises(MessageError) as e:
            decode_grid_age(msgpack.packb({**m, **change}))
        assert e.value.kind == kind


# --- the buffer ---------------------------------------------------------------------------------


def poses(buf: OdometryBuffer, *t_s: float, extra_s: float = 0.1) -> Any:
    return buf.poses(T0, np.array(t_s, dtype=np.float64), extra_s)


def test_interpolates_between_samples_on_the_shortest_arc() -> None:
    buf = OdometryBuffer()
    now = T0 + S
    assert buf.add(sample(0.0, 0.0, 0.0, 3.0), now) is None
    assert buf.add(sample(0.1, 0.1, 0.2, -3.0), now) is None  # +0.28 rad across ±π
    x, y, yaw = poses(buf, 0.05)
    assert (x[0], y[0]) == pytest.approx((0.05, 0.1))
    assert math.remainder(yaw[0] - (3.0 + (math.tau - 6.0) / 2), math.tau) == pytest.approx(0)


def test_extrapolates_from_the_twist_for_one_period_only() -> None:
    buf = OdometryBuffer()
    now = T0 + S
    # heading +y, driving forward at 1 m/s and turning at 0.5 rad/s: world velocity +y
    buf.add(sample(0.0, 0.0, 0.0, math.pi / 2, vx=1.0, vy=0.0, wz=0.5), now)
    x, y, yaw = poses(buf, 0.0, 0.05)
    assert x[1] == pytest.approx(0.0, abs=1e-12) and y[1] == pytest.approx(0.05)
    assert yaw[1] == pytest.approx(math.pi / 2 + 0.025)
    assert poses(buf, 0.11) is None  # past the newest sample by more than a period
    assert poses(buf, -0.01) is None  # before the oldest


def test_without_a_twist_extrapolates_from_the_last_two_samples() -> None:
    buf = OdometryBuffer()
    now = T0 + S
    buf.add(sample(0.0, 0.0), now)
    assert poses(buf, 0.05) is None  # one sample and no twist: no motion known
    buf.add(sample(0.1, 0.1), now)
    x, _, _ = poses(buf, 0.15)
    assert x[0] == pytest.approx(0.15)


def test_implausible_samples_are_refused_and_never_used() -> None:
    buf = OdometryBuffer()
    now = T0 + S
    assert buf.add(sample(0.0), now) is None
    assert buf.add(sample(0.1, 0.05), now) is None
    assert buf.add(sample(1.6), now) == "odom_future"  # 0.6 s ahead of now
    assert buf.add(sample(-5.0), now) == "odom_old"  # 6 s before now
    assert buf.add(sample(0.1, 0.05), now) == "odom_out_of_order"
    assert buf.add(sample(0.05), now) == "odom_out_of_order"
    assert buf.add(sample(0.2, 5.0), now) == "odom_jump"  # 49 m/s
    assert buf.add(sample(0.3, 5.0, 0.0, 3.1), now) == "odom_jump"  # agrees with no one
    assert buf.add(sample(0.3, 0.1, vx=50.0, vy=0.0, wz=0.0), now) == "odom_jump"
    assert buf.add(sample(0.3, 0.1, vx=0.5, vy=0.0, wz=30.0), now) == "odom_jump"
    assert len(buf) == 2 and buf.used == 2
    x, _, _ = poses(buf, 0.1)
    assert x[0] == pytest.approx(0.05)


def two_samples() -> tuple[OdometryBuffer, int]:
    """A buffer holding a robot driving 1 m/s along x for 0.1 s, and "now" a second later."""
    buf, now = OdometryBuffer(), T0 + S
    buf.add(sample(0.0), now)
    buf.add(sample(0.1, 0.1), now)
    return buf, now


def test_samples_that_agree_alone_for_two_periods_after_a_jump_are_a_reset() -> None:
    buf, now = two_samples()  # a track at 10 Hz: a reset spans 0.2 s
    assert buf.add(sample(0.2, 20.0), now) == "odom_jump"
    assert buf.add(sample(0.3, 20.1), now) == "odom_jump"  # agrees with the jump, 0.1 s only
    assert buf.add(sample(0.4, 20.2), now) is None  # 0.2 s alone: the odometry was reset
    assert buf.resets == 1 and len(buf) == 3
    assert poses(buf, 0.1) is None  # the old track is gone
    x, _, _ = poses(buf, 0.25)
    assert x[0] == pytest.approx(20.05)


def test_a_second_publishers_plausible_track_never_takes_the_pose_over() -> None:
    """Another publisher with a track of its own, as plausible as the robot's and five times
    as fast, interleaved with it: each real sample breaks the stranger's chain, so no reset."""
    buf, now = two_samples()
    refused = []
    for i in range(1, 40):  # 4 s of the real robot at 10 Hz (1 m/s along x)
        t = 0.1 + i * 0.1
        for k in range(5):  # the stranger: 50 Hz, its own track 30 m away
            refused.append(buf.add(sample(t - 0.1 + 0.02 * k + 0.01, 30.0 + t), now + S * i // 10))
        assert buf.add(sample(t, t), now + S * i // 10) is None  # the robot's: kept
    assert set(refused) == {"odom_jump"} and buf.resets == 0
    x, _, _ = poses(buf, 3.9)
    assert x[0] == pytest.approx(3.9)


def test_another_source_is_refused_while_the_held_one_speaks_and_may_follow_its_silence() -> None:
    buf, now = two_samples()  # the held source: frames ("odom", "base_link")
    other = Odometry(stamp_ns=T0 + S // 5, frame_id="map", x=9.0, y=9.0, yaw=0.0)
    assert buf.add(other, now) == "odom_other_source"  # never a reset by itself
    renamed = Odometry(stamp_ns=T0 + S // 5, child_frame_id="evil", x=0.2, y=0.0, yaw=0.0)
    assert buf.add(renamed, now) == "odom_other_source"
    assert len(buf) == 2 and buf.frame_id == "odom" and buf.source_changes == 0
    # The held source silent for a second (a base restarted under other names): it may follow.
    later = now + S + S // 10
    moved = Odometry(stamp_ns=later - S // 10, frame_id="map", x=9.0, y=9.0, yaw=0.0)
    assert buf.add(moved, later) is None
    assert len(buf) == 1 and buf.frame_id == "map" and buf.source_changes == 1
    assert buf.add(sample(1.05, 1.05), later) == "odom_other_source"  # the old one, back: no


def test_relative_poses_are_in_the_reference_frame() -> None:
    # the reference faces +y at (1, 1); a point 1 m further along +y is 1 m ahead of it
    x, y, yaw = relative(
        np.array([1.0]), np.array([2.0]), np.array([math.pi]), Pose(1.0, 1.0, math.pi / 2)
    )
    assert (x[0], y[0], yaw[0]) == pytest.approx((1.0, 0.0, math.pi / 2))


@pytest.mark.parametrize(
    "q",
    [(0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 2.0), (0.0, 0.0, 0.5, 0.5), (math.nan, 0, 0, 1)],
)
def test_a_ros_orientation_that_is_no_rotation_is_refused(q: tuple[float, ...]) -> None:
    """(0, 0, 0, 0) read as yaw 0 once: 77,089 samples taken, 4 resets."""
    from common.ros2.conversions import odometry_from_ros, ros_odometry

    good = ros_odometry(Odometry(stamp_ns=T0, x=1.0, y=2.0, yaw=0.5))
    assert odometry_from_ros(good).yaw == pytest.approx(0.5)
    bad = dataclasses.replace(
        good,
        pose=dataclasses.replace(
            good.pose, pose=dataclasses.replace(good.pose.pose, orientation=Quaternion(*q))
        ),
    )
    with pytest.raises(MessageError) as e:
        odometry_from_ros(bad)
    assert e.value.kind == "bad_quaternion"
    long = dataclasses.replace(good, child_frame_id="x" * 300)
    with pytest.raises(MessageError, match="child_frame_id of 300"):
        odometry_from_ros(long)


def test_the_odometry_door_refuses_large_payloads_and_a_flood_before_decoding() -> None:
    from mapper_service.odom_input import MAX_ODOM_BYTES, OdometryDoor

    now = [0.0]
    door = OdometryDoor(max_rate=100.0, burst=5.0, clock=lambda: now[0])
    assert door.refusal(100_000) == "odom_too_large"  # never read, however slow it comes
    assert door.refusal(MAX_ODOM_BYTES + 1) == "odom_too_large"
    assert [door.refusal(200) for _ in range(7)] == [None] * 5 + ["odom_too_fast"] * 2
    now[0] += 0.02  # two samples' worth at 100 Hz
    assert [door.refusal(200) for _ in range(3)] == [None, None, "odom_too_fast"]
    now[0] += 10.0  # a quiet spell refills the burst, no more
    assert [door.refusal(200) for _ in range(6)] == [None] * 5 + ["odom_too_fast"]
    assert len(encode_odometry(Odometry(stamp_ns=T0, frame_id="o" * 256,
                                        child_frame_id="b" * 256, x=1, y=2, yaw=3,
                                        vx=0.1, vy=0.2, wz=0.3))) < MAX_ODOM_BYTES  # fmt: skip


# --- the extrapolation horizon (docs/mapper.md, On a moving robot) -----------------------------


def test_the_horizon_is_one_and_a_half_of_the_longest_interval_kept_within_its_floor_and_cap() -> (
    None
):
    buf, now = OdometryBuffer(), T0 + 2 * S
    assert buf.horizon_s(0.1) == 0.0  # no sample: nothing to carry
    for t in (0.0, 0.1, 0.35, 0.45):  # still (no twist, no motion): no velocity bound
        buf.add(sample(t), now)
    assert buf.horizon_s(0.1) == pytest.approx(1.5 * 0.25)
    assert buf.horizon_s(0.5) == pytest.approx(0.5)  # at least the floor (a scan period)
    for t in np.arange(0.47, 2.5, 0.02).tolist():  # 50 Hz since, for more than KEEP_S
        buf.add(sample(t), now)
    assert buf.horizon_s(0.1) == pytest.approx(0.1)  # the 0.25 s gap has left the window
    assert buf.horizon_s(0.02) == pytest.approx(0.03)
    slow = OdometryBuffer()
    for t in (0.0, 0.4, 0.8):
        slow.add(sample(t), now)
    assert slow.horizon_s(0.1) == pytest.approx(0.5)  # 1.5 x 0.4, capped


@pytest.mark.parametrize(
    ("twist", "horizon"),
    [
        ({"vx": 2.0, "vy": 0.0, "wz": 0.0}, 0.25),  # 0.5 m at 2 m/s
        ({"vx": 0.0, "vy": -2.5, "wz": 0.0}, 0.2),  # sideways, 2.5 m/s
        ({"vx": 0.0, "vy": 0.0, "wz": -3.0}, math.pi / 12),  # π/4 at 3 rad/s
        ({"vx": 0.1, "vy": 0.0, "wz": 0.5}, 0.375),  # slow: the intervals' own
    ],
)
def test_the_horizon_never_carries_the_pose_past_half_a_metre_or_an_eighth_of_a_turn(
    twist: dict[str, float], horizon: float
) -> None:
    buf, now = OdometryBuffer(), T0 + S
    speed, turn = math.hypot(twist["vx"], twist["vy"]), twist["wz"]
    for t in (0.0, 0.25, 0.4):
        buf.add(sample(t, x=speed * t, yaw=turn * t, **twist), now)
    assert buf.horizon_s(0.1) == pytest.approx(horizon)


def test_locate_says_how_each_scan_is_placed_and_where_it_is_held() -> None:
    buf, now = OdometryBuffer(), T0 + S
    buf.add(sample(0.0, 1.0, 2.0, 0.5, vx=0.0, vy=0.0, wz=1.0), now)
    buf.add(sample(0.1, 1.0, 2.0, 0.6, vx=0.0, vy=0.0, wz=1.0), now)  # horizon 0.15 s

    def at(*t: float) -> Any:
        return buf.locate(T0, np.array(t), 0.1)

    inside = at(0.02, 0.1)
    assert (inside.placement, inside.cause, inside.held) == ("interpolated", "", None)
    assert inside.poses[2].tolist() == pytest.approx([0.52, 0.6])
    ahead = at(0.05, 0.25)
    assert (ahead.placement, ahead.cause) == ("extrapolated", "")
    assert ahead.poses[2].tolist() == pytest.approx([0.55, 0.75])
    assert ahead.horizon_s == pytest.approx(0.15)
    late = at(0.05, 0.2501)
    assert (late.placement, late.cause, late.poses) == ("held", "stale_odometry", None)
    assert late.held == Pose(1.0, 2.0, 0.6)  # the newest sample's
    early = at(-0.01, 0.05)
    assert (early.placement, early.cause) == ("held", "before_odometry")
    assert early.held == Pose(1.0, 2.0, 0.5)  # the oldest sample's: the nearest
    bare = OdometryBuffer()
    bare.add(sample(0.0, 1.0), now)  # no twist, and no second sample to tell the motion
    now_only = bare.locate(T0, np.array([0.0]), 0.1)
    assert now_only is not None and now_only.placement == "interpolated"
    alone = bare.locate(T0, np.array([0.01]), 0.1)
    assert alone is not None
    assert (alone.placement, alone.cause, alone.held) == ("held", "no_velocity", Pose(1.0, 0, 0))
    assert OdometryBuffer().locate(T0, np.array([0.0]), 0.1) is None
