"""The memory's per-cell loops, compiled (mapper_service/_memory_kernel.c): see memory.py."""

import numpy as np
import numpy.typing as npt

BLOCK_BITS: int
FIX: int

F64 = npt.NDArray[np.float64]
I32 = npt.NDArray[np.int32]
I64 = npt.NDArray[np.int64]
Raster = tuple[I32, I32, int]  # cells, blocks, bits
Grid = tuple[npt.NDArray[np.int8], npt.NDArray[np.int8], npt.NDArray[np.uint16], int, int]
Axes = tuple[I32, I32, I32, I32]  # xc, yc, xr, yr
Points = tuple[F64, F64, I64]  # x, y, seen

def axes(axes: Axes, bx: float, by: float, cos_yaw: float, sin_yaw: float, /) -> None: ...
def recall(
    raster: Raster, grid: Grid, axes: Axes, now: int, keep: int, values: tuple[int, int],
    learn: bool, /,
) -> int: ...  # fmt: skip
def points(
    points: Points, hits: tuple[F64, F64], grid: Grid, into: Points,
    pose: tuple[float, float, float, float], resolution: float, now: int, keep: int,
    values: tuple[int, int], /,
) -> tuple[int, int]: ...  # fmt: skip
def use_simd(on: bool, /) -> bool: ...
