"""``localmap snapshot``: PNG/PGM codecs, the map_saver pair, and the command against a router."""

from __future__ import annotations

import struct
import threading
import zlib
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
import zenoh

from common.keys import Keys
from common.messages import CellValues, Grid, encode_grid
from localmap.snapshot import (
    NoGrid,
    fetch_grid,
    map_saver_image,
    map_yaml,
    png_image,
    write_map_saver,
)
from localmap.snapshot.png import PngError, decode_png, encode_pgm, encode_png
from localmap.viewer.frames import BLACK, GREY, LIGHT_GREY, WHITE, grey_image
from tests.conftest import Router, Service
from tests.test_viewer_frames import _grid

KEYS = Keys("snap")


def _filtered_png(img: npt.NDArray[np.uint8], ftype: int) -> bytes:
    """A PNG whose rows all use filter ``ftype`` (what browsers' encoders mix freely)."""
    h, w, ch = img.shape
    raw = img.reshape(h, w * ch).astype(np.int32)
    out = bytearray()
    prev = np.zeros(w * ch, np.int32)
    for y in range(h):
        line = raw[y]
        left = np.concatenate([np.zeros(ch, np.int32), line[:-ch]])
        ul = np.concatenate([np.zeros(ch, np.int32), prev[:-ch]])
        if ftype == 0:
            pred = np.zeros_like(line)
        elif ftype == 1:
            pred = left
        elif ftype == 2:
            pred = prev
        elif ftype == 3:
            pred = (left + prev) // 2
        else:
            p = left + prev - ul
            pa, pb, pc = abs(p - left), abs(p - prev), abs(p - ul)
            pred = np.where((pa <= pb) & (pa <= pc), left, np.where(pb <= pc, prev, ul))
        out.append(ftype)
        out += ((line - pred) & 0xFF).astype(np.uint8).tobytes()
        prev = line

    def chunk(kind: bytes, data: bytes) -> bytes:
        crc = zlib.crc32(kind + data) & 0xFFFFFFFF
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", crc)

    colour = {3: 2, 4: 6}[ch]
    head = struct.pack(">IIBBBBB", w, h, 8, colour, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", head)
        + chunk(b"IDAT", zlib.compress(bytes(out)))
        + chunk(b"IEND", b"")
    )


@pytest.mark.parametrize("ftype", [0, 1, 2, 3, 4])
@pytest.mark.parametrize("channels", [3, 4])
def test_png_decoder_reads_every_filter(ftype: int, channels: int) -> None:
    img = np.random.default_rng(ftype).integers(0, 256, (9, 13, channels)).astype(np.uint8)
    np.testing.assert_array_equal(decode_png(_filtered_png(img, ftype)), img)


def test_png_round_trip_grey_and_colour() -> None:
    rng = np.random.default_rng(3)
    for shape in [(5, 7), (4, 6, 3), (3, 2, 4)]:
        img = rng.integers(0, 256, shape).astype(np.uint8)
        np.testing.assert_array_equal(decode_png(encode_png(img)), img)
    with pytest.raises(PngError):
        decode_png(b"GIF89a")
    with pytest.raises(ValueError):
        encode_png(np.zeros((2, 2, 2), np.uint8))


def test_png_snapshot_uses_the_palette_and_scale() -> None:
    data = np.array([0, 100, 50, 25, 0, 0], np.int8)  # row 0: free occ unknown; row 1: pf free free
    g = _grid(3, 2, data=data)
    img = png_image(g, scale=2)
    assert img.shape == (4, 6)
    # +y up: grid row 1 is the top of the picture
    assert img[0, 0] == LIGHT_GREY and img[1, 1] == LIGHT_GREY and img[0, 2] == WHITE
    assert list(img[3, ::2]) == [WHITE, BLACK, GREY]
    np.testing.assert_array_equal(img[::2, ::2], grey_image(g))


def test_map_saver_is_trinary_and_flipped() -> None:
    data = np.array([0, 25, 40, 50, 65, 100, -1, 101], np.int8)
    g = _grid(8, 1, data=data)
    assert map_saver_image(g).tolist() == [[254, 254, 205, 205, 0, 0, 205, 0]]
    ros = _grid(2, 2, data=np.array([-1, 0, 100, -1], np.int8), values=CellValues(unknown=-1))
    assert map_saver_image(ros).tolist() == [[0, 205], [205, 254]]


def test_map_yaml_and_pgm_files(tmp_path: Path) -> None:
    g = _grid(4, 3)
    pgm, yaml = write_map_saver(g, tmp_path / "room")
    assert (pgm.name, yaml.name) == ("room.pgm", "room.yaml")
    text = yaml.read_text()
    assert text == map_yaml(g, "room.pgm")
    assert "image: room.pgm\n" in text
    assert "resolution: 0.040000\n" in text
    assert "origin: [-0.100000, -0.060000, 0.000000]\n" in text
    assert "negate: 0\n" in text and "occupied_thresh: 0.65\n" in text
    assert "free_thresh: 0.196\n" in text
    body = pgm.read_bytes()
    assert body.startswith(b"P5\n")
    assert body.endswith(map_saver_image(g).tobytes())
    assert b"\n4 3\n255\n" in body
    with pytest.raises(ValueError):
        encode_pgm(np.zeros((2, 2, 3), np.uint8))


@pytest.fixture
def queryable(zsession: zenoh.Session) -> Iterator[Grid]:
    g = _grid(40, 30, seq=12)
    payload = encode_grid(g)
    qbl = zsession.declare_queryable(
        KEYS.grid,
        lambda q: q.reply(KEYS.grid, payload, encoding=zenoh.Encoding(Grid.ENCODING)),
        complete=True,
    )
    yield g
    qbl.undeclare()


def _run(spawn: type[Service], router: Router, *args: str) -> tuple[int, str]:
    svc = spawn(["-m", "localmap", "snapshot", *router.client_args, "--prefix", KEYS.prefix, *args])
    code = svc.proc.wait(30)
    svc.stop()
    return code, "\n".join(svc.lines)


def test_snapshot_command_writes_png_and_pgm(
    spawn: type[Service], router: Router, queryable: Grid, tmp_path: Path
) -> None:
    code, out = _run(spawn, router, "--out", str(tmp_path / "map.png"))
    assert code == 0, out
    assert "wrote" in out and "grid 12, 40 x 30 cells" in out
    np.testing.assert_array_equal(
        decode_png((tmp_path / "map.png").read_bytes()), grey_image(queryable)
    )
    code, out = _run(spawn, router, "--pgm", "--out", str(tmp_path / "room"))
    assert code == 0, out
    assert (tmp_path / "room.pgm").is_file() and (tmp_path / "room.yaml").is_file()


def test_snapshot_without_a_mapper_fails_clearly(spawn: type[Service], router: Router) -> None:
    code, out = _run(spawn, router, "--timeout", "0.5", "--out", "/nonexistent/x.png")
    assert code == 1
    assert "no grid on snap/grid within 0.5 s" in out and "mapper running" in out


def test_fetch_falls_back_to_the_published_grids(router: Router, zsession: zenoh.Session) -> None:
    stop = threading.Event()

    def publish() -> None:
        while not stop.wait(0.05):
            zsession.put(KEYS.grid, encode_grid(_grid(seq=99)))

    t = threading.Thread(target=publish)
    t.start()
    client = router.client()
    try:
        assert fetch_grid(client, KEYS, timeout=5.0).seq == 99
        with pytest.raises(NoGrid):
            fetch_grid(client, Keys("elsewhere"), timeout=0.3)
    finally:
        stop.set()
        t.join()
        client.close()
