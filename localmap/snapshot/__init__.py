"""``localmap snapshot``: the latest grid as a picture.

The grid comes from the mapper's queryable (a ``get`` on ``<prefix>/grid``), or failing that
from the next grid published there. It is written either as a PNG in the viewer's palette
(white free, black occupied, grey unknown, light grey probably free), or as the ROS
``map_saver`` pair: a trinary PGM (254 free, 0 occupied, 205 unknown) and its YAML, which
``map_server`` / nav2's ``map_server`` load as they are. The pictures are drawn by
:mod:`localmap.render`, as the viewer's are: +x to the right and +y up.
"""

from __future__ import annotations

import errno
from pathlib import Path

from common.messages import Grid
from localmap.render import (
    MAX_PIXELS,
    OCCUPIED_PERCENT,
    encode_pgm,
    encode_png,
    grey_image,
    map_saver_image,
)


def map_yaml(grid: Grid, image: str) -> str:
    """The YAML map_server reads next to the PGM (origin: the pose of cell (0, 0)'s corner)."""
    x, y, _ = grid.position
    yaw = grid.yaw
    return (
        f"image: {image}\n"
        f"resolution: {grid.resolution:.6f}\n"
        f"origin: [{x:.6f}, {y:.6f}, {yaw:.6f}]\n"
        "negate: 0\n"
        f"occupied_thresh: {OCCUPIED_PERCENT / 100:.2f}\n"
        # 0.196 = (255 - 205) / 255: map_server reads 205 back as unknown, 254 as free.
        "free_thresh: 0.196\n"
    )


def write_png(grid: Grid, out: Path, scale: int = 1) -> Path:
    """The PNG, ``scale`` pixels per cell; an OSError (nothing allocated) if that would be more
    than :data:`~localmap.render.MAX_PIXELS`."""
    w, h = grid.width * scale, grid.height * scale
    if w * h > MAX_PIXELS:
        why = f"{w} x {h} pixels is more than a snapshot draws ({MAX_PIXELS}); lower --scale"
        raise OSError(errno.EFBIG, why, str(out))
    out.write_bytes(encode_png(grey_image(grid, scale)))
    return out


def write_map_saver(grid: Grid, out: Path) -> tuple[Path, Path]:
    """``out`` with suffixes .pgm and .yaml; the YAML names the PGM relative to itself."""
    pgm, yaml = out.with_suffix(".pgm"), out.with_suffix(".yaml")
    pgm.write_bytes(encode_pgm(map_saver_image(grid)))
    yaml.write_text(map_yaml(grid, pgm.name))
    return pgm, yaml
