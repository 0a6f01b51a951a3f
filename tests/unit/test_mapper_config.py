"""The mapper's options: flag > LOCALMAP_* > TOML [mapper] > default, and every option reaches
the grid spec."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from common.messages import ROS_VALUES, CellValues
from common.pose import Pose
from common.settings import SettingsError, resolve
from mapper_service.__main__ import COMMAND
from mapper_service.config import OPTIONS, MapperSettings, settings_from
from mapper_service.fusion import ScannerMount
from mapper_service.grid import GridSpec
from mapper_service.scanner_options import parse_scanner


def settings(argv: list[str], env: dict[str, str] | None = None) -> MapperSettings:
    ns = COMMAND.parser().parse_args(argv)
    return settings_from(resolve(ns, OPTIONS, section="mapper", env=env or {}))


def test_defaults_are_the_original_design() -> None:
    s = settings([])
    assert s.spec == GridSpec()
    assert s.prefix == "localmap" and s.stale_timeout == 0.5 and s.frame_id == ""
    assert s.spec.values == CellValues(free=0, occupied=100, unknown=50, probably_free=25)
    assert s.spec.no_echo_range is None and s.spec.footprint is None


def test_every_option_reaches_the_spec() -> None:
    s = settings(
        [
            "--width=200",
            "--height=100",
            "--resolution=0.05",
            "--values=ros",
            "--probably-free=0",
            "--no-echo-range=6",
            "--mount-x=0.2",
            "--mount-y=-0.1",
            "--mount-yaw=3.14",
            "--upside-down",
            "--min-range=0.1",
            "--max-range=4",
            "--angle-min=-1.5",
            "--angle-max=1.5",
            "--footprint=-0.3,-0.25,0.3,0.25",
            "--frame-id=base_link",
            "--stale-timeout=2",
            "--prefix=bot1",
        ]
    )
    sp = s.spec
    assert (sp.width, sp.height, sp.resolution) == (200, 100, 0.05)
    assert sp.values == CellValues(free=0, occupied=100, unknown=-1, probably_free=0)
    assert sp.no_echo_range == 6.0
    assert sp.mount == Pose(0.2, -0.1, 3.14, upside_down=True)
    assert (sp.min_range, sp.max_range) == (0.1, 4.0)
    assert (sp.angle_min, sp.angle_max) == (-1.5, 1.5)
    assert sp.footprint == (-0.3, -0.25, 0.3, 0.25)
    assert (s.frame_id, s.stale_timeout, s.prefix) == ("base_link", 2.0, "bot1")


def test_flag_beats_env_beats_file(tmp_path: Path) -> None:
    toml = tmp_path / "localmap.toml"
    toml.write_text('prefix = "shared"\n[mapper]\nwidth = 120\nheight = 80\nvalues = "ros"\n')
    env = {"LOCALMAP_SETTINGS": str(toml), "LOCALMAP_WIDTH": "150"}
    s = settings([], env)
    assert (s.spec.width, s.spec.height, s.prefix) == (150, 80, "shared")
    assert s.spec.values == ROS_VALUES
    assert settings(["--width", "90"], env).spec.width == 90
    assert settings([], {"LOCALMAP_UPSIDE_DOWN": "yes"}).spec.mount.upside_down is True
    assert settings([], {"LOCALMAP_NO_ECHO_RANGE": "max"}).spec.no_echo_range is None
    assert settings([], {"LOCALMAP_MAX_RANGE": "inf"}).spec.max_range == math.inf


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--resolution", "0"], "positive"),
        (["--width", "x"], "--width"),
        (["--free", "300"], "int8"),
        (["--values", "rainbow"], "rainbow"),
        (["--footprint", "1,2"], "x_min"),
        (["--footprint=1,0,0,1"], "footprint"),
        (["--footprint=0,0;1,0;1,1;0.5,-1"], "crosses"),
        (["--shadow-angle", "0"], "positive"),
        (["--shadow-mode", "veiling"], "edges, laser_filters"),
        (["--speckle-window", "0"], "1..1000"),
        (["--inflation-radius", "nan"], "finite"),
        (["--inflation-radius", "20"], "at most 250"),
        (["--mount-x", "50"], "not inside"),
        (["--prefix", "a b"], "prefix"),
        (["--min-range", "3", "--max-range", "2"], "max_range"),
        (["--no-echo-range", "-1"], "negative"),
        (["--stale-timeout", "inf"], "positive"),  # would turn staleness off
        (["--max-beams", "65537"], "1..65536"),
        (["--max-beams", "0"], "1..65536"),
        (["--mount-x", "nan"], "finite"),
    ],
)
def test_bad_values_are_one_line_settings_errors(argv: list[str], needle: str) -> None:
    with pytest.raises(SettingsError, match=needle) as e:
        settings(argv)
    assert "\n" not in str(e.value)


def test_typed_at_their_defaults_and_unbounded_where_infinity_means_no_limit() -> None:
    s = settings([])
    assert s.max_beams == 8192 and s.spec.max_range == math.inf
    assert settings(["--max-beams", "65536"]).max_beams == 65536
    crop = settings(["--angle-min=-inf", "--angle-max", "inf", "--no-echo-range", "inf"]).spec
    assert (crop.angle_min, crop.angle_max, crop.no_echo_range) == (-math.inf, math.inf, math.inf)


def test_planner_options_reach_the_filters_and_the_costmap() -> None:
    off = settings([])
    assert (off.shadow, off.speckle, off.inflation) == (None, None, None)  # off by default
    s = settings(
        ["--shadow-filter", "--shadow-angle", "12", "--shadow-window", "2", "--speckle-filter"],
        {"LOCALMAP_SPECKLE_WINDOW": "3", "LOCALMAP_INFLATION_RADIUS": "0.55"},
    )
    assert s.shadow is not None and (s.shadow.angle, s.shadow.window) == (12.0, 2)
    assert s.shadow.neighbors == 1 and s.shadow.mode == "edges"  # the default mode
    lf = settings(["--shadow-filter"], {"LOCALMAP_SHADOW_MODE": "laser_filters"}).shadow
    assert lf is not None and lf.mode == "laser_filters"
    assert s.speckle is not None and (s.speckle.window, s.speckle.max_range) == (3, 2.0)
    assert s.inflation is not None and s.inflation.inflation_radius == 0.55
    assert (s.inflation.inscribed_radius, s.inflation.cost_scaling_factor) == (0.0, 10.0)
    poly = settings([], {"LOCALMAP_FOOTPRINT": "-0.3,-0.2; 0.3,-0.2; 0.3,0.2; -0.3,0.2"})
    assert poly.spec.footprint == ((-0.3, -0.2), (0.3, -0.2), (0.3, 0.2), (-0.3, 0.2))


def scanners(argv: list[str], env: dict[str, str]) -> tuple[ScannerMount, ...]:
    """The named scanners the mapper's own command (flags, environment, settings file) gives."""
    ns = COMMAND.parser().parse_args(argv)
    return settings_from(resolve(ns, COMMAND.options, section="mapper", env=env)).scanners


def test_scanners_from_flags_env_and_settings_file(tmp_path: Path) -> None:
    toml = tmp_path / "robot.toml"
    toml.write_text(
        "[mapper.scanners.front]\nx = 0.2\n\n"
        '[mapper.scanners.rear]\nx = -0.2\nyaw = 3.14159\nupside_down = true\nframe_id = "r"\n'
    )
    from_file = scanners(["--settings", str(toml)], env={})
    assert from_file == (
        ScannerMount("front", Pose(0.2)),
        ScannerMount("rear", Pose(-0.2, 0.0, 3.14159, upside_down=True), frame_id="r"),
    )
    env = {"LOCALMAP_SCANNERS": "left=0,0.1,1.5; right=0,-0.1,-1.5,upside-down"}
    from_env = scanners(["--settings", str(toml)], env=env)
    assert [m.name for m in from_env] == ["left", "right"] and from_env[1].pose.upside_down
    flags = scanners(["--scanner", "a=1,2,3", "--settings", str(toml)], env=env)
    assert flags == (ScannerMount("a", Pose(1.0, 2.0, 3.0)),)  # flags beat the rest, whole
    assert scanners([], env={}) == ()  # none: one unnamed scanner, as before
    toml.write_text("[mapper.scanners.front]\nx = 0.2\nheight = 1\n")
    with pytest.raises(ValueError, match="unknown key 'height'"):
        scanners(["--settings", str(toml)], env={})
    toml.write_text('[mapper.scanners.front]\nx = "ahead"\n')
    with pytest.raises(ValueError, match=r"scanners.front.x must be a number"):
        scanners(["--settings", str(toml)], env={})
    assert parse_scanner(" rear = -0.2, 0, 3.14, upside-down ").pose.upside_down
    front, rear = ScannerMount("front", Pose(0.2)), ScannerMount("rear", Pose(-0.2))
    given = settings_from(
        resolve(COMMAND.parser().parse_args([]), OPTIONS, section="mapper", env={}), [front, rear]
    )
    assert given.scanners == (front, rear)
