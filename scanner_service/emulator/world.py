"""A 2-D world the emulated scanner looks at, and the URG-04LX's optics on top of it.

Geometry is in metres and the scanner's frame follows the device: step ``AFRT`` (384) looks
along the scanner's heading and higher steps turn counter-clockwise. Every beam of a scan is
cast in one vectorised NumPy pass (769 beams × a few dozen shapes), so a 10 Hz stream costs
well under a millisecond. Each beam is cast at the instant the mirror points that way, so a
moving obstacle smears across a scan as it does on the real device.

:meth:`World.measure` turns the geometry into what the device would report: millimetres with
the spec sheet's noise, and error codes (< 20) where the real sensor gives no distance.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from common.pose import Pose
from scanner_service.emulator.echoes import intensity

Point = tuple[float, float]
FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

# URG-04LX(-UG01) constants (PP reply; docs/scip.md §6).
ARES = 1024
AMIN = 44
AMAX = 725
AFRT = 384
STEPS = 769  # steps 0..768; 768 is at +135°
DMIN_MM = 20
DMAX_MM = 5600

# Error codes the optics model produces (docs/scip.md §7: 0, 6 and 7 are the common ones).
CODE_NO_ECHO = 0  # nothing within range
CODE_OTHER = 6  # weak/absent echo: dark surface, grazing incidence, random dropout
CODE_NEIGHBOURS = 7  # an error step whose two neighbours are errors too
CODE_UNMEASURABLE = 19  # steps outside AMIN..AMAX (behaviour of the real device unverified)


@dataclass(frozen=True, slots=True)
class Sweep:
    """What one scan covers, as PP says it: ``steps`` values (0..steps-1), ARES steps a turn,
    step AFRT ahead, AMIN..AMAX measurable, DMIN..DMAX mm. The default is the URG-04LX's."""

    ares: int = ARES
    amin: int = AMIN
    amax: int = AMAX
    afrt: int = AFRT
    steps: int = STEPS
    dmin_mm: int = DMIN_MM
    dmax_mm: int = DMAX_MM


URG_SWEEP = Sweep()


def pose_to_dict(pose: Pose) -> dict[str, float]:
    """The world file's ``scanner`` object: the heading (the direction of step AFRT) in degrees."""
    return {"x": pose.x, "y": pose.y, "heading_deg": math.degrees(pose.yaw)}


def pose_from_dict(d: Mapping[str, Any]) -> Pose:
    return Pose(float(d.get("x", 0.0)), float(d.get("y", 0.0)), _rad(d.get("heading_deg", 0.0)))


class Motion(Protocol):
    """The robot carrying the scanner: its world pose at each of ``times`` (the device's clock,
    s), as arrays (x, y, yaw). :class:`~.drive.Driven` is one."""

    def poses(self, times: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]: ...


@dataclass(frozen=True, slots=True)
class Wall:
    """A polyline of wall segments; ``closed`` joins the last point back to the first."""

    points: tuple[Point, ...]
    closed: bool = False
    dark: bool = False

    def segments(self) -> list[tuple[Point, Point]]:
        pts = list(self.points)
        if self.closed and len(pts) > 2:
            pts.append(pts[0])
        return list(itertools.pairwise(pts))


@dataclass(frozen=True, slots=True)
class Box:
    """A rectangle ``size`` = (width along its x, depth along its y), rotated by ``angle``."""

    center: Point
    size: Point
    angle: float = 0.0  # radians
    dark: bool = False

    def corners(self) -> list[Point]:
        c, s = math.cos(self.angle), math.sin(self.angle)
        hw, hd = self.size[0] / 2, self.size[1] / 2
        local = [(-hw, -hd), (hw, -hd), (hw, hd), (-hw, hd)]
        return [(self.center[0] + c * u - s * v, self.center[1] + s * u + c * v) for u, v in local]


@dataclass(frozen=True, slots=True)
class Circle:
    """A round obstacle: a pillar, a table leg, a bin."""

    center: Point
    radius: float
    dark: bool = False


@dataclass(frozen=True, slots=True)
class Mover:
    """A circle walking a closed waypoint loop at constant ``speed`` (m/s), starting at
    ``path[0]`` at t = 0."""

    path: tuple[Point, ...]
    radius: float
    speed: float
    dark: bool = False

    def position(self, t: FloatArray | float) -> FloatArray:
        """Centre(s) at time(s) ``t``: shape (..., 2)."""
        pts = np.asarray(self.path, dtype=np.float64)
        if len(pts) == 1 or self.speed == 0:
            return np.broadcast_to(pts[0], (*np.shape(t), 2)).astype(np.float64)
        loop = np.vstack([pts, pts[:1]])
        seg = np.diff(loop, axis=0)
        lengths = np.hypot(seg[:, 0], seg[:, 1])
        cum = np.concatenate([[0.0], np.cumsum(lengths)])
        total = cum[-1]
        d = np.mod(np.asarray(t, dtype=np.float64) * self.speed, total)
        i = np.clip(np.searchsorted(cum, d, side="right") - 1, 0, len(seg) - 1)
        frac = np.divide(d - cum[i], lengths[i], out=np.zeros_like(d), where=lengths[i] > 0)
        out: FloatArray = loop[i] + seg[i] * np.asarray(frac)[..., None]
        return out


@dataclass(frozen=True, slots=True)
class Optics:
    """The sensor model on top of the geometry (spec sheet: ±30 mm to 1 m, ±3 % beyond).

    Noise is Gaussian with σ = tolerance/2, clipped to the tolerance, so every reading stays
    inside the spec sheet's band. ``dropout`` is the chance per beam of a spurious code 6;
    beams meeting a surface at more than ``grazing_deg`` from its normal also give code 6.
    A dark surface still returns a distance on ``dark_return`` of its beams when noise is on
    (never when it is off), so it shows as the mix of 6, 7 and stray readings real data has.
    """

    dropout: float = 0.005
    grazing_deg: float = 82.0
    dark_return: float = 0.3


@dataclass(frozen=True)
class Hit:
    """Raycast result per beam: distance (m, inf for no hit), dark flag, |cos incidence|."""

    distance: FloatArray
    dark: npt.NDArray[np.bool_]
    cos_incidence: FloatArray


@dataclass(frozen=True)
class World:
    """Static shapes, moving obstacles and the scanner's pose: an :class:`.echoes.RangeSource`."""

    walls: tuple[Wall, ...] = ()
    boxes: tuple[Box, ...] = ()
    circles: tuple[Circle, ...] = ()
    movers: tuple[Mover, ...] = ()
    pose: Pose = field(default_factory=Pose)
    optics: Optics = field(default_factory=Optics)
    # With a robot, ``pose`` is where the scanner sits on it (the robot at the world's origin
    # facing +x): each beam is cast from the scanner's pose at the beam's own time.
    robot: Motion | None = None
    # The steps, resolution and range of the scanner looking (the model's PP numbers).
    sweep: Sweep = URG_SWEEP
    # Flattened geometry for the raycast, derived once from the shapes above.
    _seg: FloatArray = field(init=False, repr=False, compare=False)
    _seg_dark: npt.NDArray[np.bool_] = field(init=False, repr=False, compare=False)
    _circ: FloatArray = field(init=False, repr=False, compare=False)
    _circ_dark: npt.NDArray[np.bool_] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        segs: list[tuple[Point, Point, bool]] = []
        for w in self.walls:
            segs += [(a, b, w.dark) for a, b in w.segments()]
        for b in self.boxes:
            cs = b.corners()
            segs += [(cs[i], cs[(i + 1) % 4], b.dark) for i in range(4)]
        arr = np.array([[*a, *b] for a, b, _ in segs], dtype=np.float64).reshape(-1, 4)
        object.__setattr__(self, "_seg", arr)
        object.__setattr__(self, "_seg_dark", np.array([d for *_, d in segs], dtype=bool))
        circ = np.array([[*c.center, c.radius] for c in self.circles], dtype=np.float64)
        object.__setattr__(self, "_circ", circ.reshape(-1, 3))
        object.__setattr__(self, "_circ_dark", np.array([c.dark for c in self.circles], bool))

    @staticmethod
    def step_angles(steps: npt.ArrayLike, sweep: Sweep = URG_SWEEP) -> FloatArray:
        """Beam angle (rad) of each step in the scanner's frame: 0 at AFRT, CCW positive."""
        return (np.asarray(steps, dtype=np.float64) - sweep.afrt) * (2 * math.pi / sweep.ares)

    def origins(self, times: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The scanner's world pose (x, y, heading) at each of ``times``: arrays like
        ``times`` on a robot; standing still, 0-d arrays (one pose, cheaper to broadcast)."""
        p = self.pose
        if self.robot is None:
            return np.array(p.x), np.array(p.y), np.array(p.yaw)
        rx, ry, ryaw = self.robot.poses(times)
        c, s = np.cos(ryaw), np.sin(ryaw)
        return rx + c * p.x - s * p.y, ry + s * p.x + c * p.y, ryaw + p.yaw

    def raycast(self, angles: npt.ArrayLike, times: npt.ArrayLike = 0.0) -> Hit:
        """Cast one beam per angle (scanner frame) at the matching time (s), each from the
        scanner's pose at its time."""
        theta = np.asarray(angles, dtype=np.float64)
        t = np.broadcast_to(np.asarray(times, dtype=np.float64), theta.shape)
        ox, oy, heading = self.origins(t)
        ang = heading + self.pose.sign * theta
        ux, uy = np.cos(ang), np.sin(ang)
        best = np.full(ang.shape, np.inf)
        dark = np.zeros(ang.shape, dtype=bool)
        cosi = np.ones(ang.shape)

        seg = self._seg
        if len(seg):
            ax, ay = seg[:, 0] - ox[..., None], seg[:, 1] - oy[..., None]
            dx, dy = seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]
            denom = ux[:, None] * dy - uy[:, None] * dx  # cross(u, d)
            with np.errstate(divide="ignore", invalid="ignore"):
                dist = (ax * dy - ay * dx) / denom  # cross(a, d) / cross(u, d)
                s = (ax * uy[:, None] - ay * ux[:, None]) / denom  # cross(a, u) / cross(u, d)
            ok = (np.abs(denom) > 1e-12) & (dist > 1e-9) & (s >= 0) & (s <= 1)
            dist = np.where(ok, dist, np.inf)
            j = np.argmin(dist, axis=1)
            d = dist[np.arange(len(ang)), j]
            closer = d < best
            best = np.where(closer, d, best)
            dark = np.where(closer, self._seg_dark[j], dark)
            seglen = np.hypot(dx, dy)[j]
            c = np.abs(denom[np.arange(len(ang)), j]) / np.where(seglen > 0, seglen, 1)
            cosi = np.where(closer, c, cosi)

        static = self._circ
        centres = [np.broadcast_to(static[:, None, :2], (len(static), len(ang), 2))]
        radii = [static[:, 2]]
        darks = [self._circ_dark]
        for m in self.movers:
            centres.append(m.position(t)[None])
            radii.append(np.array([m.radius]))
            darks.append(np.array([m.dark]))
        cen = np.concatenate(centres)  # (K, N, 2)
        if len(cen):
            r = np.concatenate(radii)[:, None]
            wx, wy = cen[..., 0] - ox, cen[..., 1] - oy  # (K, N)
            b = wx * ux + wy * uy
            disc = b * b - (wx * wx + wy * wy - r * r)
            root = np.sqrt(np.maximum(disc, 0))
            dist = np.where((disc >= 0) & (b - root > 1e-9), b - root, np.inf)
            k = np.argmin(dist, axis=0)
            n = np.arange(len(ang))
            d = dist[k, n]
            closer = d < best
            best = np.where(closer, d, best)
            dark = np.where(closer, np.concatenate(darks)[k], dark)
            dh = np.where(closer, d, 0.0)
            hx, hy = ux * dh - wx[k, n], uy * dh - wy[k, n]
            c = np.abs(hx * ux + hy * uy) / np.where(closer, r[k, 0], 1.0)
            cosi = np.where(closer, c, cosi)
        return Hit(best, dark, cosi)

    def measure(self, t0: float, period: float, rng: np.random.Generator | None = None) -> IntArray:
        """Raw device values for steps 0..768 (the :attr:`sweep`'s steps) of the scan starting
        at ``t0``.

        ``rng=None`` gives the exact geometry (no noise, no random dropouts); the deterministic
        codes (0 beyond range, 6/7 on dark surfaces and at grazing incidence) remain.
        """
        return self._measure(t0, period, rng, with_intensity=False)[0]

    def measure_intensity(
        self, t0: float, period: float, rng: np.random.Generator | None = None
    ) -> tuple[IntArray, IntArray]:
        """:meth:`measure` and each step's intensity (:func:`.echoes.intensity`)."""
        values, strength = self._measure(t0, period, rng, with_intensity=True)
        assert strength is not None
        return values, strength

    def _measure(
        self, t0: float, period: float, rng: np.random.Generator | None, *, with_intensity: bool
    ) -> tuple[IntArray, IntArray | None]:
        sw = self.sweep
        n = sw.steps
        steps = np.arange(n)
        hit = self.raycast(self.step_angles(steps, sw), t0 + steps * (period / sw.ares))
        mm = hit.distance * 1000.0
        if rng is not None:
            finite = np.isfinite(mm)
            tol = np.where(mm <= 1000.0, 30.0, 0.03 * np.where(finite, mm, 0.0))
            mm = mm + np.clip(rng.normal(0.0, 1.0, mm.shape) * tol / 2, -tol, tol)
        mm = np.where(np.isfinite(mm), mm, sw.dmax_mm + 1)
        values = np.rint(mm).astype(np.int64)
        dark = hit.dark
        if rng is not None:
            dark = dark & (rng.random(n) >= self.optics.dark_return)
        weak = dark | (hit.cos_incidence < math.cos(math.radians(self.optics.grazing_deg)))
        if rng is not None and self.optics.dropout > 0:
            weak |= rng.random(n) < self.optics.dropout
        far = values > sw.dmax_mm
        values[weak | (values < sw.dmin_mm)] = CODE_OTHER
        values[far] = CODE_NO_ECHO
        err = values < DMIN_MM
        both = np.zeros(n, dtype=bool)
        both[1:-1] = err[:-2] & err[2:]
        values[(values == CODE_OTHER) & both] = CODE_NEIGHBOURS
        values[: sw.amin] = CODE_UNMEASURABLE
        values[sw.amax + 1 :] = CODE_UNMEASURABLE
        if not with_intensity:  # the noise stream stays what it was before ME existed
            return values, None
        strength = intensity(hit.distance, hit.dark, hit.cos_incidence, rng)
        # nothing came back, or the step is not measured; a weak echo (6, 7) keeps its own
        strength[(values == CODE_NO_ECHO) | (values == CODE_UNMEASURABLE)] = 0
        return values, strength

    def to_dict(self) -> dict[str, Any]:
        """The JSON world-file form (see docs/emulator.md); angles in degrees."""
        out: dict[str, Any] = {
            "scanner": pose_to_dict(self.pose),
            "walls": [
                {"points": [list(p) for p in w.points], "closed": w.closed, "dark": w.dark}
                for w in self.walls
            ],
            "boxes": [
                {
                    "center": list(b.center),
                    "size": list(b.size),
                    "angle_deg": math.degrees(b.angle),
                    "dark": b.dark,
                }
                for b in self.boxes
            ],
            "circles": [
                {"center": list(c.center), "radius": c.radius, "dark": c.dark} for c in self.circles
            ],
            "movers": [
                {
                    "path": [list(p) for p in m.path],
                    "radius": m.radius,
                    "speed": m.speed,
                    "dark": m.dark,
                }
                for m in self.movers
            ],
            "optics": {
                "dropout": self.optics.dropout,
                "grazing_deg": self.optics.grazing_deg,
                "dark_return": self.optics.dark_return,
            },
        }
        return out


def world_from_dict(data: Mapping[str, Any]) -> World:
    """Build a world from its JSON form, raising ``ValueError`` with the offending key."""
    known = {"scanner", "walls", "boxes", "circles", "movers", "optics", "comment"}
    if not isinstance(data, Mapping):
        raise ValueError("world file must hold a JSON object")
    extra = set(data) - known
    if extra:
        raise ValueError(f"unknown world keys: {', '.join(sorted(extra))}")
    try:
        pose = pose_from_dict(data.get("scanner", {}))
        walls = tuple(
            Wall(_points(w["points"], 2), bool(w.get("closed", False)), bool(w.get("dark", False)))
            for w in _items(data, "walls")
        )
        boxes = tuple(
            Box(
                _point(b["center"]),
                _point(b["size"]),
                _rad(b.get("angle_deg", 0.0)),
                bool(b.get("dark", False)),
            )
            for b in _items(data, "boxes")
        )
        circles = tuple(
            Circle(_point(c["center"]), _positive(c["radius"]), bool(c.get("dark", False)))
            for c in _items(data, "circles")
        )
        movers = tuple(
            Mover(
                _points(m["path"], 1),
                _positive(m["radius"]),
                float(m.get("speed", 0.5)),
                bool(m.get("dark", False)),
            )
            for m in _items(data, "movers")
        )
        op = data.get("optics", {})
        optics = Optics(
            float(op.get("dropout", 0.005)),
            float(op.get("grazing_deg", 82.0)),
            float(op.get("dark_return", 0.3)),
        )
    except KeyError as e:
        raise ValueError(f"world file: missing key {e}") from None
    except (TypeError, AttributeError) as e:
        raise ValueError(f"world file: malformed entry ({e})") from None
    if any(b.size[0] <= 0 or b.size[1] <= 0 for b in boxes):
        raise ValueError("world file: box sizes must be positive")
    return World(walls, boxes, circles, movers, pose, optics)


def load_world(path: str | Path) -> World:
    """Read a JSON world file (format in docs/emulator.md)."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as e:
        raise ValueError(f"cannot read world file {path}: {e.strerror}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"world file {path}: invalid JSON at line {e.lineno}: {e.msg}") from None
    return world_from_dict(data)


def default_world() -> World:
    """An 8 × 6 m room with the scanner in the middle facing +x.

    A table (four legs), a rotated cabinet, a pillar, a dark panel on the right-hand wall, a
    1 m doorway in the left-hand wall (beams through it see nothing within 5.6 m) and a person
    (r = 0.2 m) walking a 5.8 m loop in front of the scanner at 0.5 m/s.
    """
    # Room x ∈ [-4, 4], y ∈ [-3, 3]; the doorway is the gap x ∈ [2, 3] in the wall y = +3.
    room = Wall(((2.0, 3.0), (-4.0, 3.0), (-4.0, -3.0), (4.0, -3.0), (4.0, 3.0), (3.0, 3.0)))
    dark_panel = Wall(((0.4, -2.98), (1.1, -2.98)), dark=True)  # a black glossy panel
    legs = tuple(
        Circle((2.5 + dx, -1.5 + dy), 0.025) for dx in (-0.55, 0.55) for dy in (-0.35, 0.35)
    )
    pillar = Circle((-1.5, 1.8), 0.15)
    cabinet = Box((3.5, 1.0), (0.5, 1.0), math.radians(12))
    person = Mover(((1.0, 0.3), (3.0, 0.3), (3.0, -0.6), (1.0, -0.6)), radius=0.2, speed=0.5)
    return World(
        walls=(room, dark_panel), boxes=(cabinet,), circles=(*legs, pillar), movers=(person,)
    )


def _items(data: Mapping[str, Any], key: str) -> Iterable[Mapping[str, Any]]:
    items = data.get(key, [])
    if not isinstance(items, list) or not all(isinstance(i, Mapping) for i in items):
        raise ValueError(f"world file: {key!r} must be a list of objects")
    return items


def _point(p: Any) -> Point:
    if not isinstance(p, Sequence) or len(p) != 2:
        raise ValueError(f"world file: {p!r} is not an [x, y] pair")
    return (float(p[0]), float(p[1]))


def _points(ps: Any, least: int) -> tuple[Point, ...]:
    if not isinstance(ps, list) or len(ps) < least:
        raise ValueError(f"world file: need a list of at least {least} [x, y] points")
    return tuple(_point(p) for p in ps)


def _positive(x: Any) -> float:
    v = float(x)
    if not v > 0:
        raise ValueError(f"world file: radius {x!r} must be positive")
    return v


def _rad(deg: Any) -> float:
    return math.radians(float(deg))
