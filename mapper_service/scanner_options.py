"""The ``--scanner NAME=X,Y,YAW[,upside-down]`` option's parsing (flags, ``LOCALMAP_SCANNERS``,
``[mapper.scanners.NAME]`` tables): each named scanner and its mount, checked once; the option
itself is the field :attr:`mapper_service.config.MapperSettings.scanners`."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from common.messages import MAX_SOURCES
from common.pose import Pose
from common.settings import MAX_ANGLE, SettingsError, angle, finite, parse_bool
from mapper_service.fusion import ScannerMount

__all__ = ["SCANNER_FORM", "no_twice", "parse_scanner", "scanner_tables"]

SCANNER_FORM = "NAME=X,Y,YAW[,upside-down]"
_TABLE_KEYS = {"x", "y", "yaw", "upside_down", "frame_id"}


def no_twice(scanners: Sequence[ScannerMount]) -> None:
    """No name twice, and no more scanners than a grid can name (its ``sources``)."""
    if len(scanners) > MAX_SOURCES:
        msg = f"{len(scanners)} scanners: a grid names at most {MAX_SOURCES} (its sources)"
        raise SettingsError(msg)
    names = [m.name for m in scanners]
    if dup := sorted({n for n in names if names.count(n) > 1}):
        msg = f"scanner {dup[0]!r} is given twice"
        raise SettingsError(msg)


def parse_scanner(text: str) -> ScannerMount:
    """``NAME=X,Y,YAW[,upside-down]`` → a mount; ValueError with a one-line reason."""
    name, eq, pose = text.strip().partition("=")
    parts = [p.strip() for p in pose.split(",")]
    if not eq or len(parts) not in (3, 4):
        msg = f"scanner {text!r}: expected {SCANNER_FORM}"
        raise ValueError(msg)
    flip = len(parts) == 4
    if flip and parts[3].lower() not in ("upside-down", "upside_down"):
        msg = f"scanner {text!r}: the fourth part can only be 'upside-down', not {parts[3]!r}"
        raise ValueError(msg)
    try:
        x, y = (finite(p) for p in parts[:2])
        yaw = angle(parts[2])
    except ValueError as e:
        msg = f"scanner {text!r}: {e}"
        raise ValueError(msg) from None
    return ScannerMount(name.strip(), Pose(x, y, yaw, upside_down=flip))


def _from_table(name: str, t: Any, where: str) -> ScannerMount:
    if not isinstance(t, dict):
        msg = f"{where}: scanners.{name} must be a table ([mapper.scanners.{name}])"
        raise ValueError(msg)
    if unknown := sorted(set(t) - _TABLE_KEYS):
        msg = f"{where}: scanners.{name}: unknown key {unknown[0]!r} (use {sorted(_TABLE_KEYS)})"
        raise ValueError(msg)
    pose: dict[str, float] = {}
    for k in ("x", "y", "yaw"):
        v = t.get(k, 0.0)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            msg = f"{where}: scanners.{name}.{k} must be a number, not {v!r}"
            raise ValueError(msg)
        pose[k] = float(v)
    if not -MAX_ANGLE <= pose["yaw"] <= MAX_ANGLE:
        msg = f"{where}: scanners.{name}.yaw {pose['yaw']:g} is not within ±2π rad"
        raise ValueError(msg)
    flip = t.get("upside_down", False)
    flip = flip if isinstance(flip, bool) else parse_bool(str(flip))
    frame = t.get("frame_id", "")
    if not isinstance(frame, str):
        msg = f"{where}: scanners.{name}.frame_id must be a string"
        raise ValueError(msg)
    return ScannerMount(name, Pose(**pose, upside_down=flip), frame_id=frame)


def scanner_tables(tables: Mapping[str, Any], where: str) -> tuple[ScannerMount, ...]:
    return tuple(_from_table(n, t, where) for n, t in tables.items())
