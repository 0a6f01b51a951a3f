"""The memory's per-cell loops, compiled (mapper_service/_memory_kernel.c): see memory.py."""

import numpy as np
import numpy.typing as npt

BLOCK_BITS: int
FIX: int

def recall(
    cells: npt.NDArray[np.int32],
    blocks: npt.NDArray[np.int32],
    bits: int,
    data: npt.NDArray[np.int8],
    out: npt.NDArray[np.int8],
    age: npt.NDArray[np.uint16],
    width: int,
    height: int,
    xc: npt.NDArray[np.int32],
    yc: npt.NDArray[np.int32],
    xr: npt.NDArray[np.int32],
    yr: npt.NDArray[np.int32],
    now: int,
    keep: int,
    unknown: int,
    free: int,
    learn: bool,
    /,
) -> int: ...
def axes(
    xc: npt.NDArray[np.int32],
    yc: npt.NDArray[np.int32],
    xr: npt.NDArray[np.int32],
    yr: npt.NDArray[np.int32],
    bx: float,
    by: float,
    cos_yaw: float,
    sin_yaw: float,
    /,
) -> None: ...
def points(
    px: npt.NDArray[np.float64],
    py: npt.NDArray[np.float64],
    pt: npt.NDArray[np.int64],
    hx: npt.NDArray[np.float64],
    hy: npt.NDArray[np.float64],
    data: npt.NDArray[np.int8],
    out: npt.NDArray[np.int8],
    age: npt.NDArray[np.uint16],
    npx: npt.NDArray[np.float64],
    npy: npt.NDArray[np.float64],
    npt_: npt.NDArray[np.int64],
    width: int,
    height: int,
    resolution: float,
    x: float,
    y: float,
    cos_yaw: float,
    sin_yaw: float,
    now: int,
    keep: int,
    free: int,
    occupied: int,
    /,
) -> tuple[int, int]: ...
def use_simd(on: bool, /) -> bool: ...
