"""``python -m scanner_service.emulator``: run the emulator on a pty (or, with ``--tcp
HOST:PORT``, on TCP) until SIGINT/SIGTERM.

Prints exactly one line, ``emulator ready: <slave path or socket:// URL>[ link: <link>]``, once
the pty is open or the port listens, so scripts and tests can wait for it. Bad flags exit 2
with a one-line reason.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Sequence
from pathlib import Path

from common.cli import LOG_LEVELS, PREFIX, Command, Failed, Invocation, run
from common.pose import Pose
from common.settings import (
    InvalidValue,
    Option,
    SettingsError,
    choice,
    default_of,
    finite,
    options_of,
    settings_of,
)
from scanner_service.emulator.config import (
    DEFAULT_SERIAL,
    INITIAL_STATES,
    MODEL_NAMES,
    DeviceConfig,
    firmware_version,
)
from scanner_service.emulator.faults import Faults
from scanner_service.emulator.models import DEFAULT_MODEL, model_named
from scanner_service.emulator.robot import Robot, RobotSettings
from scanner_service.emulator.server import Emulator
from scanner_service.emulator.world import default_world, load_world, pose_from_dict

PROG = "localmap-emulator"


def _whole(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        msg = f"{text!r} is not a whole number"
        raise InvalidValue(msg) from None


def _pose(text: str) -> Pose:
    parts = text.split(",")
    if len(parts) != 3:
        raise InvalidValue(f"{text!r} is not X,Y,HEADING_DEG")
    try:
        x, y, heading = (finite(p) for p in parts)
    except ValueError:
        raise InvalidValue(f"{text!r}: the pose must be finite numbers X,Y,HEADING_DEG") from None
    if not -360 <= heading <= 360:
        raise InvalidValue(f"{text!r}: the heading is not within ±360 degrees")
    return pose_from_dict({"x": x, "y": y, "heading_deg": heading})


def _scan_numbers(text: str) -> tuple[int, ...]:
    try:
        numbers = tuple(int(n) for n in text.split(","))
    except ValueError:
        raise InvalidValue(f"{text!r} is not a list of scan numbers") from None
    if min(numbers) < 1:
        raise InvalidValue(f"{text!r}: scan numbers start at 1")
    return numbers


def _firmware(text: str) -> str:
    try:
        firmware_version(text)
    except ValueError as e:
        raise InvalidValue(str(e)) from None
    return text


def _model(text: str) -> str:
    try:
        return model_named(text).name
    except ValueError as e:
        raise InvalidValue(str(e)) from None


def _tcp(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (port 0: a free one) → (HOST, PORT)."""
    host, colon, port = text.rpartition(":")
    if not colon or not host or not port.isdigit() or int(port) > 65535:
        raise InvalidValue(f"{text!r} is not HOST:PORT (e.g. 127.0.0.1:10940; port 0: any free)")
    return host, int(port)


def _device(name: str) -> object:
    return default_of(DeviceConfig, name)


# Each flag's default is the device's or the faults' own (DeviceConfig, Faults): written there.
OPTIONS = (
    Option(
        "model",
        _model,
        default_of(DeviceConfig, "model"),
        "the Hokuyo to emulate: " + ", ".join(MODEL_NAMES),
        metavar="MODEL",
    ),
    Option(
        "tcp",
        _tcp,
        None,
        "serve on TCP instead of a pty, as an Ethernet model does (port 0: any free one)",
        metavar="HOST:PORT",
    ),
    Option("link", Path, None, "keep this symlink at the pty", metavar="PATH"),
    Option("world", Path, None, "JSON world (default: built-in)", metavar="FILE"),
    Option(
        "pose",
        _pose,
        None,
        "the scanner's pose in the world (m, m, degrees within ±360), instead of the world's own",
        metavar="X,Y,HEADING_DEG",
    ),
    Option(
        "serial",
        str,
        None,
        "the serial number VV reports; give each of several emulated scanners its own",
        metavar="TEXT",
        shown=DEFAULT_SERIAL,
    ),
    Option(
        "firmware",
        _firmware,
        None,
        "the firmware VV reports (default: the model's); on a URG before 3.2.00 HS is refused",
        metavar="VERSION",
        shown=model_named(DEFAULT_MODEL).firmware,
    ),
    Option(
        "replay_file",
        Path,
        None,
        "serve this sensor-to-host file",
        flags=("--replay",),
        metavar="BIN",
    ),
    Option("replay_host", Path, None, "host-to-sensor lines for --replay", metavar="TXT"),
    Option(
        "period",
        finite,
        None,
        "scan period (s; default: the model's, 0.1 on a URG, 0.025 on a UTM or UST)",
        metavar="S",
    ),
    Option("clock_start", _whole, _device("clock_start"), "ms counter at power-on", metavar="MS"),
    Option(
        "corrupt_rate",
        finite,
        default_of(Faults, "corrupt_rate"),
        "chance a scan is corrupted",
        metavar="P",
    ),
    Option(
        "bad_char_scans",
        _scan_numbers,
        (),
        "these scans (1 = the first sent) carry a non-SCIP character under a good checksum",
        metavar="N[,N...]",
    ),
    Option(
        "bad_pp",
        _whole,
        default_of(Faults, "bad_pp"),
        "the first K PP replies say AMAX:10000 (beyond the 4-digit step encoding)",
        metavar="K",
    ),
    Option(
        "qt_inflight",
        finite,
        _device("qt_inflight"),
        "chance one more scan precedes a QT reply",
        metavar="P",
    ),
    Option("seed", _whole, _device("seed"), "seed for noise and faults", metavar="SEED"),
    Option("no_noise", str, False, "exact ranges, no random dropouts", flag=True),
    Option(
        "initial_state",
        choice(*INITIAL_STATES),
        _device("initial_state"),
        "what a previous process left behind: " + ", ".join(INITIAL_STATES),
        metavar="STATE",
    ),
    Option("log_level", choice(*LOG_LEVELS), "warning", ", ".join(LOG_LEVELS), metavar="LEVEL"),
    *options_of(RobotSettings),  # --drive and its odometry (robot.py)
    PREFIX,
)

COMMAND = Command(
    prog=PROG,
    description="Emulate a Hokuyo SCIP 2.0 scanner (URG, UTM, UST) on a pty or on TCP.",
    section="emulator",
    options=OPTIONS,
    zenoh=True,  # a session opens only with --odom: the SCIP side never needs one
)


def _build(args: argparse.Namespace, robot: Robot) -> Emulator:
    """The emulator the flags describe; ``ValueError`` with a one-line reason if they clash."""
    if args.replay_file is not None:
        if args.world is not None or args.pose is not None or args.serial is not None:
            raise ValueError("--world, --pose and --serial cannot be combined with --replay")
        if robot.drive is not None:
            raise ValueError("--drive cannot be combined with --replay (a recording cannot move)")
        try:
            if args.tcp is not None or args.model != DEFAULT_MODEL:
                raise ValueError("--tcp and --model cannot be combined with --replay")
            return Emulator.replay(args.replay_file, args.replay_host, link=args.link)
        except OSError as e:
            raise ValueError(f"cannot read replay file: {e.filename}: {e.strerror}") from None
    if args.replay_host is not None:
        raise ValueError("--replay-host needs --replay")
    if args.tcp is not None and args.link is not None:
        raise ValueError("--link names a pty: it cannot be combined with --tcp")
    world = load_world(args.world) if args.world is not None else None
    if args.pose is not None:
        world = dataclasses.replace(world or default_world(), pose=args.pose)
    if robot.drive is not None:
        world = robot.place(world or default_world())
    config = DeviceConfig(
        world=world,
        model=args.model,
        period=args.period,
        clock_start=args.clock_start,
        initial_state=args.initial_state,
        seed=args.seed,
        noise=not args.no_noise,
        qt_inflight=args.qt_inflight,
        serial=DEFAULT_SERIAL if args.serial is None else args.serial,
        firmware=args.firmware,
    )
    faults = Faults(
        corrupt_rate=args.corrupt_rate,
        seed=args.seed,
        bad_char_scans=args.bad_char_scans,
        bad_pp=args.bad_pp,
    )
    return Emulator(config, link=args.link, faults=faults, listen=args.tcp)


def _emulate(inv: Invocation) -> int:
    try:
        robot = Robot(settings_of(RobotSettings, inv.settings), seed=inv.settings["seed"])
        emulator = _build(argparse.Namespace(**inv.settings), robot)
    except ValueError as e:
        raise SettingsError(str(e)) from None
    try:
        emulator.start()
    except OSError as e:
        raise Failed(f"cannot start: {e}") from None
    try:
        if robot.publishes:
            robot.publish(inv.session, inv.keys)
        link = f" link: {emulator.link}" if emulator.link is not None else ""
        print(f"emulator ready: {emulator.path}{link}", flush=True)
        inv.stop.wait()
    finally:
        robot.stop()
        emulator.stop()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run(COMMAND, argv, _emulate)


if __name__ == "__main__":
    sys.exit(main())
