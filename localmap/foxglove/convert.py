"""localmap messages as Foxglove's own schemas (``foxglove.Grid``, ``foxglove.LaserScan``,
``foxglove.FrameTransform``), built with the Foxglove SDK's message classes.

The grid keeps its cells and gains the article's colours. Each cell is five bytes
(``cell_stride`` 5): the cell's int8 value (field ``value``, the Grid v1 ``data`` unchanged),
then ``red``, ``green``, ``blue`` and ``alpha`` (uint8), the grey of :func:`localmap.render.palette`
with alpha 255. With those four fields present, the 3D panel's colour mode "RGBA (separate
fields)" draws the grid exactly as the web viewer does; choosing the colour field ``value``
(gradient or colormap) draws the raw values instead. Rows go along +y from the grid's corner,
as in Grid v1 and ``nav_msgs/OccupancyGrid``, so the layouts are the same byte for byte.
"""

from __future__ import annotations

import math

import numpy as np
from foxglove.messages import (
    FrameTransform,
    Grid,
    LaserScan,
    PackedElementField,
    PackedElementFieldNumericType,
    Pose,
    Quaternion,
    Timestamp,
    Vector2,
    Vector3,
)

from common.messages import Grid as LocalGrid
from common.messages import Scan
from common.ros2.conversions import static_transform
from common.status import Mount
from localmap.render import costmap_palette, palette

__all__ = [
    "CELL_FIELDS",
    "CELL_STRIDE",
    "frame_transform",
    "grid_cells",
    "to_foxglove_grid",
    "to_laser_scan",
    "to_timestamp",
]

NS = 1_000_000_000
CELL_STRIDE = 5  # value, red, green, blue, alpha
CELL_FIELDS = (
    ("value", 0, PackedElementFieldNumericType.Int8),
    ("red", 1, PackedElementFieldNumericType.Uint8),
    ("green", 2, PackedElementFieldNumericType.Uint8),
    ("blue", 3, PackedElementFieldNumericType.Uint8),
    ("alpha", 4, PackedElementFieldNumericType.Uint8),
)
OPAQUE = 255


def to_timestamp(stamp_ns: int) -> Timestamp:
    """A UNIX time in ns as Foxglove's (sec, nsec); OverflowError or ValueError beyond its
    range (before 1970, after 2106)."""
    sec, nsec = divmod(stamp_ns, NS)
    return Timestamp(sec, nsec)


def grid_cells(grid: LocalGrid, *, costmap: bool = False) -> bytes:
    """The grid's cells, five bytes each: the int8 value, then the palette's RGBA (for a
    costmap, RViz's costmap colours: cost 0 transparent)."""
    value = np.ascontiguousarray(grid.data, np.int8).reshape(-1).view(np.uint8)
    cells = np.empty((value.size, CELL_STRIDE), np.uint8)
    cells[:, 0] = value
    if costmap:
        cells[:, 1:] = costmap_palette()[value]
        return cells.tobytes()
    grey = palette(grid.values)[value]
    cells[:, 1] = grey
    cells[:, 2] = grey
    cells[:, 3] = grey
    cells[:, 4] = OPAQUE
    return cells.tobytes()


def to_foxglove_grid(grid: LocalGrid, *, costmap: bool = False) -> Grid:
    x, y, z = grid.position
    qx, qy, qz, qw = grid.orientation
    return Grid(
        timestamp=to_timestamp(grid.stamp_ns),
        frame_id=grid.frame_id,
        pose=Pose(
            position=Vector3(x=x, y=y, z=z),
            orientation=Quaternion(x=qx, y=qy, z=qz, w=qw),
        ),
        column_count=grid.width,
        cell_size=Vector2(x=grid.resolution, y=grid.resolution),
        row_stride=grid.width * CELL_STRIDE,
        cell_stride=CELL_STRIDE,
        fields=[PackedElementField(name=n, offset=o, type=t) for n, o, t in CELL_FIELDS],
        data=grid_cells(grid, costmap=costmap),
    )


def to_laser_scan(scan: Scan) -> LaserScan:
    """The scan in its own frame (identity pose): ranges as they are (+inf no echo, NaN
    invalid), from ``angle_min`` to ``angle_max`` as the ROS 2 LaserScan copy has them, and
    the device's intensities when the scan has them (Foxglove colours a scan by them)."""
    return LaserScan(
        timestamp=to_timestamp(scan.stamp_ns),
        frame_id=scan.frame_id,
        pose=Pose(
            position=Vector3(x=0.0, y=0.0, z=0.0),
            orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
        ),
        start_angle=scan.angle_min,
        end_angle=scan.angle_max,
        ranges=scan.ranges.astype(np.float64).tolist(),
        intensities=scan.intensities.astype(np.float64).tolist(),
    )


def frame_transform(parent: str, child: str, mount: Mount, stamp_ns: int) -> FrameTransform:
    """The scanner frame ``child`` in the grid frame ``parent``, at the mapper's mount pose:
    the same transform as the mapper's ``/tf_static`` (x, y and the ``--mount-z`` height; yaw
    about z, then roll π when mounted upside down)."""
    t = static_transform(
        parent,
        child,
        xyz=(mount.x, mount.y, mount.z),
        yaw=mount.yaw,
        roll=math.pi if mount.upside_down else 0.0,
    ).transforms[0]
    v, q = t.transform.translation, t.transform.rotation
    return FrameTransform(
        timestamp=to_timestamp(stamp_ns),
        parent_frame_id=parent,
        child_frame_id=child,
        translation=Vector3(x=v.x, y=v.y, z=v.z),
        rotation=Quaternion(x=q.x, y=q.y, z=q.z, w=q.w),
    )
