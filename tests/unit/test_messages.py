"""Wire messages: round trips, golden vectors, and every kind of malformed payload."""

from __future__ import annotations

import json
import math
from typing import Any

import msgpack
import numpy as np
import pytest

from common.messages import (
    Grid,
    MessageError,
    Scan,
    Status,
    decode_grid,
    decode_scan,
    decode_status,
    encode_grid,
    encode_scan,
    encode_status,
)
from tests.golden import (
    DATA,
    expected_grid_json,
    expected_scan_json,
    golden_grid,
    golden_scan,
    golden_scan_echoes,
    golden_scan_intensity,
)

_PLAIN = (DATA / "scan_v1.json").read_text()


def _floats(values: list[Any]) -> list[float]:
    return [float(v) for v in values]


def test_scan_golden_vector_decodes_to_documented_values() -> None:
    payload = (DATA / "scan_v1.msgpack").read_bytes()
    want = json.loads((DATA / "scan_v1.json").read_text())
    scan = decode_scan(payload)
    raw_map = msgpack.unpackb(payload)
    assert set(raw_map) == set(want)
    for key in ("seq", "stamp_ns", "device_stamp_ms", "frame_id", "range_min", "range_max"):
        assert getattr(scan, key) == want[key]
    np.testing.assert_array_equal(scan.ranges, np.array(_floats(want["ranges"]), np.float32))
    np.testing.assert_array_equal(scan.angles, np.array(_floats(want["angles"]), np.float32))
    assert scan.raw.tolist() == want["raw"]
    assert scan.device.serial == want["device"]["serial"]
    # and the encoder still produces these exact bytes
    assert encode_scan(golden_scan()) == payload


def test_scan_golden_vector_with_intensities_decodes_to_documented_values() -> None:
    """Scan v1's optional ``intensities``: the same fields as the plain vector, and one more."""
    payload = (DATA / "scan_v1_intensity.msgpack").read_bytes()
    want = json.loads((DATA / "scan_v1_intensity.json").read_text())
    scan = decode_scan(payload)
    assert set(msgpack.unpackb(payload)) == set(want) == {*json.loads(_PLAIN), "intensities"}
    assert scan.intensities.dtype == np.float32
    assert scan.intensities.tolist() == want["intensities"]
    assert expected_scan_json(scan) == want
    assert encode_scan(golden_scan_intensity()) == payload


def test_scan_golden_vector_with_echoes_decodes_to_documented_values() -> None:
    """Scan v1's optional multi-echo fields: the intensity vector's, and three more."""
    payload = (DATA / "scan_v1_echoes.msgpack").read_bytes()
    want = json.loads((DATA / "scan_v1_echoes.json").read_text())
    scan = decode_scan(payload)
    more = {"echo_ranges", "echo_intensities", "echo"}
    assert set(msgpack.unpackb(payload)) == set(want) == {*json.loads(_PLAIN), "intensities", *more}
    assert expected_scan_json(scan) == want
    assert scan.echo == "last" and scan.echo_ranges.size == 3 * scan.ranges.size
    assert encode_scan(golden_scan_echoes()) == payload


def test_a_scan_v1_reader_ignores_fields_it_does_not_know() -> None:
    """How ``intensities`` stays optional: a reader skips a field it does not know (here one
    added after it), and a vector without the field decodes exactly as the plain one."""
    more = msgpack.unpackb((DATA / "scan_v1_intensity.msgpack").read_bytes())
    known = decode_scan(msgpack.packb(more))
    later = decode_scan(msgpack.packb({**more, "a_later_field": [1, 2, 3]}))
    assert expected_scan_json(later) == expected_scan_json(known)
    del more["intensities"]
    more["device"] = msgpack.unpackb((DATA / "scan_v1.msgpack").read_bytes())["device"]
    assert msgpack.packb(more) == (DATA / "scan_v1.msgpack").read_bytes()


def test_grid_golden_vector_decodes_to_documented_values() -> None:
    payload = (DATA / "grid_v1.msgpack").read_bytes()
    want = json.loads((DATA / "grid_v1.json").read_text())
    g = decode_grid(payload)
    assert g.data.tolist() == want["data"]
    assert list(g.position) == want["origin"]["position"]
    assert (g.width, g.height, g.resolution) == (want["width"], want["height"], want["resolution"])
    assert encode_grid(golden_grid()) == payload
    assert expected_grid_json(g) == want


def test_scan_json_expectation_matches_object() -> None:
    assert expected_scan_json(golden_scan()) == json.loads((DATA / "scan_v1.json").read_text())


def test_scan_roundtrip_keeps_special_floats() -> None:
    s = decode_scan(encode_scan(golden_scan()))
    assert math.isinf(s.ranges[0]) and s.ranges[0] > 0
    assert math.isnan(s.ranges[6])
    assert s.ranges.dtype == np.float32


def test_status_roundtrip() -> None:
    st = Status(role="scanner", stamp_ns=5, state="streaming", fields={"rate_hz": 10.0})
    got = decode_status(encode_status(st))
    assert got == st


def _scan_map(**changes: Any) -> bytes:
    m = msgpack.unpackb(encode_scan(golden_scan()))
    for k, v in changes.items():
        if v is ...:
            del m[k]
        else:
            m[k] = v
    return bytes(msgpack.packb(m))


@pytest.mark.parametrize(
    ("payload", "kind"),
    [
        (b"\xc1\x00", "not_msgpack"),
        (b"not msgpack at all", "not_msgpack"),
        (msgpack.packb([1, 2, 3]), "not_msgpack"),
        (_scan_map(schema="localmap.Grid"), "schema"),
        (_scan_map(schema=...), "schema"),
        (_scan_map(version=2), "version"),
        (_scan_map(version=True), "version"),
        (_scan_map(seq=...), "missing_field"),
        (_scan_map(ranges=...), "missing_field"),
        (_scan_map(seq="1"), "field_type"),
        (_scan_map(seq=True), "field_type"),
        (_scan_map(range_max="far"), "field_type"),
        (_scan_map(ranges=[1.0, 2.0]), "field_type"),
        (_scan_map(ranges=b"\x00" * 30), "array_size"),
        (_scan_map(ranges=b"\x00" * 28), "array_size"),
        (
            _scan_map(angles=np.array([0, 1, np.nan, 0, 0, 0, 0, 0], "<f4").tobytes()),
            "non_finite_angles",
        ),
        (_scan_map(angles=np.array([np.inf] * 8, "<f4").tobytes()), "non_finite_angles"),
        (
            _scan_map(
                ranges=np.zeros(70_000, "<f4").tobytes(),
                angles=np.zeros(70_000, "<f4").tobytes(),
                raw=b"",
            ),
            "too_many_beams",
        ),
        (_scan_map(range_min=float("nan")), "field_value"),
    ],
)
def test_bad_scans_are_rejected_by_kind(payload: bytes, kind: str) -> None:
    with pytest.raises(MessageError) as ei:
        decode_scan(payload)
    assert ei.value.kind == kind
    assert isinstance(ei.value, ValueError)


def test_optional_scan_fields_may_be_absent() -> None:
    s = decode_scan(_scan_map(raw=..., device=..., time_increment=..., device_stamp_ms=...))
    assert s.raw.size == 0
    assert s.device.model == ""


def test_grid_rejects_size_mismatch() -> None:
    m = msgpack.unpackb(encode_grid(golden_grid()))
    m["width"] = 5
    with pytest.raises(MessageError) as ei:
        decode_grid(msgpack.packb(m))
    assert ei.value.kind == "array_size"


def test_encodings_name_schema_and_version() -> None:
    assert Scan.ENCODING == "application/msgpack;localmap.Scan.v1"
    assert Grid.ENCODING == "application/msgpack;localmap.Grid.v1"


def test_peek_seq_reads_the_seq_alone_and_never_raises() -> None:
    from common.messages import peek_seq

    grid = golden_grid()
    assert peek_seq(encode_grid(grid)) == grid.seq == 7
    assert peek_seq(msgpack.packb({"a": b"x" * 10_000, "seq": 2**40})) == 2**40
    for bad in (
        b"",
        b"\xc1",
        b"\x91\x01",
        msgpack.packb({"seq": True}),
        msgpack.packb({"seq": 2**63}),
    ):
        assert peek_seq(bad) is None, bad
    assert peek_seq(encode_grid(grid)[:3]) is None  # cut short


def test_a_status_past_its_bound_is_refused_unread() -> None:
    """Every consumer decodes each status in Zenoh's thread: a megabyte one is refused by its
    size alone, while the largest a mapper sends passes."""
    from common.messages import MAX_STATUS_BYTES
    from common.status import MapperStatus, Mount

    big = MapperStatus(mounts={f"s{i:02d}": Mount(1.0, 2.0, 3.0) for i in range(64)})
    payload = encode_status(big.to_status(1))
    assert len(payload) < MAX_STATUS_BYTES // 2
    assert decode_status(payload).fields["mounts"]["s63"]["yaw"] == 3.0
    bomb = encode_status(
        Status(role="mapper", stamp_ns=1, state="mapping", fields={"x": "y" * MAX_STATUS_BYTES})
    )
    with pytest.raises(MessageError) as e:
        decode_status(bomb)
    assert e.value.kind == "too_large"
