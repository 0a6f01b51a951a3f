"""Reading the viewer's binary frames back, as the page does (the product only writes them:
:mod:`localmap.viewer.frames`): the tests decode what the viewer sent with these."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from common.messages import CellValues
from localmap.render import U8
from localmap.viewer.frames import (
    AGE_HEAD,
    AGE_MAGIC,
    COSTMAP_MAGIC,
    GRID_HEAD,
    GRID_MAGIC,
    GRID_SCALARS,
    INTENSITY_SCAN_MAGIC,
    SCAN_HEAD,
    SCAN_MAGIC,
)


class FrameError(ValueError):
    """Bytes that are not a frame this module wrote."""


@dataclass(frozen=True, slots=True, eq=False)
class GridFrame:
    """A decoded grid frame (what the page reads)."""

    seq: int
    stamp_ns: int
    scan_seq: int
    width: int
    height: int
    resolution: float
    origin: tuple[float, float, float]  # x, y, yaw of the corner of cell (0, 0)
    values: CellValues
    stale: bool
    palette: U8
    data: npt.NDArray[np.int8]


def decode_grid_frame(frame: bytes) -> GridFrame:
    """A grid frame, or a costmap frame (its ``palette`` then 1024 bytes: RGBA)."""
    lut = 1024 if frame[:4] == COSTMAP_MAGIC else 256
    if len(frame) < GRID_HEAD.size + lut or frame[:4] not in (GRID_MAGIC, COSTMAP_MAGIC):
        raise FrameError("not a grid frame")
    head = GRID_HEAD.unpack_from(frame)[1:]
    n = len(GRID_SCALARS)
    scalars = dict(zip(GRID_SCALARS, head[:n], strict=True))
    origin, values, stale = head[n : n + 3], head[n + 3 : n + 7], head[n + 7]
    w, h = scalars["width"], scalars["height"]
    start = GRID_HEAD.size + lut
    if len(frame) != start + w * h:
        raise FrameError(f"grid frame of {len(frame)} bytes for {w} x {h} cells")
    return GridFrame(
        **scalars,
        origin=origin,
        values=CellValues(*values),  # in field order, as dataclasses.astuple packed them
        stale=bool(stale),
        palette=np.frombuffer(frame, np.uint8, lut, GRID_HEAD.size),
        data=np.frombuffer(frame, np.int8, w * h, start),
    )


@dataclass(frozen=True, slots=True, eq=False)
class ScanFrame:
    seq: int
    stamp_ns: int
    pose: tuple[float, float, float]
    x: npt.NDArray[np.float32]
    y: npt.NDArray[np.float32]
    name: str = ""  # the scanner's name; "" for the unnamed scanner
    intensities: npt.NDArray[np.float32] | None = None  # an LMSI frame's, one per point


def decode_scan_frame(frame: bytes) -> ScanFrame:
    if len(frame) < SCAN_HEAD.size or frame[:4] not in (SCAN_MAGIC, INTENSITY_SCAN_MAGIC):
        raise FrameError("not a scan frame")
    _, seq, stamp, n, size, px, py, pyaw = SCAN_HEAD.unpack_from(frame)
    arrays = 3 if frame[:4] == INTENSITY_SCAN_MAGIC else 2
    end = SCAN_HEAD.size + 4 * arrays * n
    if len(frame) != end + size:
        raise FrameError(f"scan frame of {len(frame)} bytes for {n} points and a {size}-byte name")
    x, y, *rest = (
        np.frombuffer(frame, "<f4", n, SCAN_HEAD.size + 4 * i * n) for i in range(arrays)
    )
    name = frame[end:].decode("ascii", "replace")
    return ScanFrame(
        seq=seq,
        stamp_ns=stamp,
        pose=(px, py, pyaw),
        x=x,
        y=y,
        name=name,
        intensities=next(iter(rest), None),
    )


def decode_age_frame(frame: bytes) -> tuple[int, npt.NDArray[np.bool_]]:
    """(the grid's seq, which cells are remembered) of an age frame."""
    if len(frame) < AGE_HEAD.size or frame[:4] != AGE_MAGIC:
        raise FrameError("not an age frame")
    _, seq, w, h = AGE_HEAD.unpack_from(frame)
    if len(frame) != AGE_HEAD.size + w * h:
        raise FrameError(f"age frame of {len(frame)} bytes for {w} x {h} cells")
    return seq, np.frombuffer(frame, np.uint8, w * h, AGE_HEAD.size) != 0
