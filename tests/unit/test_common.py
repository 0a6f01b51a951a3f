"""Settings precedence, Zenoh flags, keys and the rate-limited log."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import pytest
import zenoh

from common.keys import Keys
from common.ratelimit import RateLimitedLog
from common.settings import Option, SettingsError, add_options, resolve
from common.zenoh_setup import (
    ZenohConfigError,
    add_zenoh_arguments,
    zenoh_config,
    zenoh_options,
)

OPTS = (
    Option("port", str, None, "port"),
    Option("skip", int, 0, "skip"),
    Option("verbose_thing", str, "x", "a thing"),
    Option("quiet", bool, False, "a switch", flag=True),
)


def _parse(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_options(p, OPTS)
    return p.parse_args(argv)


def test_flag_beats_env_beats_file_beats_default(tmp_path: Path) -> None:
    f = tmp_path / "s.toml"
    f.write_text('port = "file-port"\nskip = 3\n[scanner]\nverbose_thing = "from-section"\n')
    env = {"LOCALMAP_SKIP": "5"}
    got = resolve(
        _parse(["--port", "flag-port", "--settings", str(f)]), OPTS, section="scanner", env=env
    )
    assert got == {"port": "flag-port", "skip": 5, "verbose_thing": "from-section", "quiet": False}
    got = resolve(_parse([]), OPTS, section="scanner", env={"LOCALMAP_SETTINGS": str(f)})
    assert got["port"] == "file-port"
    assert got["skip"] == 3
    got = resolve(_parse([]), OPTS, section="mapper", env={})
    assert got == {"port": None, "skip": 0, "verbose_thing": "x", "quiet": False}


def test_bool_switch_from_env_and_flag() -> None:
    assert resolve(_parse(["--quiet"]), OPTS, section="s", env={})["quiet"] is True
    assert resolve(_parse([]), OPTS, section="s", env={"LOCALMAP_QUIET": "yes"})["quiet"] is True
    with pytest.raises(SettingsError, match="LOCALMAP_QUIET"):
        resolve(_parse([]), OPTS, section="s", env={"LOCALMAP_QUIET": "maybe"})


def test_bad_values_name_their_source(tmp_path: Path) -> None:
    with pytest.raises(SettingsError, match="--skip"):
        resolve(_parse(["--skip", "two"]), OPTS, section="s", env={})
    with pytest.raises(SettingsError, match="LOCALMAP_SKIP"):
        resolve(_parse([]), OPTS, section="s", env={"LOCALMAP_SKIP": "two"})
    bad = tmp_path / "bad.toml"
    bad.write_text("this is = = not toml")
    with pytest.raises(SettingsError, match="settings file"):
        resolve(_parse(["--settings", str(bad)]), OPTS, section="s", env={})
    with pytest.raises(SettingsError, match="settings file"):
        resolve(_parse(["--settings", str(tmp_path / "missing.toml")]), OPTS, section="s", env={})


def _zparse(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_zenoh_arguments(p)
    return p.parse_args(argv)


def test_zenoh_flags_override_the_file(tmp_path: Path) -> None:
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "peer", connect: { endpoints: ["tcp/10.0.0.1:7447"] } }')
    ns = _zparse(
        [
            "-c",
            str(f),
            "-m",
            "client",
            "-e",
            "tcp/127.0.0.1:1",
            "-e",
            "tcp/127.0.0.1:2",
            "--no-multicast-scouting",
            "--cfg",
            "transport/link/tx/lease:2000",
        ]
    )
    conf = zenoh_config(zenoh_options(ns), env={})
    assert json.loads(conf.get_json("mode")) == "client"
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"]
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("transport/link/tx/lease")) == 2000


def test_zenoh_config_env_is_used_without_flag(tmp_path: Path) -> None:
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "client" }')
    conf = zenoh_config(zenoh_options(_zparse([])), env={"ZENOH_CONFIG": str(f)})
    assert json.loads(conf.get_json("mode")) == "client"
    # without the flag, scouting is left to the file / Zenoh's default (not forced off)
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is not False


@pytest.mark.parametrize(
    "argv",
    [["-e", "127.0.0.1:7447"], ["--cfg", "novalue"], ["--cfg", "mode:not-json5-{"]],
)
def test_bad_zenoh_flags(argv: list[str]) -> None:
    with pytest.raises(ZenohConfigError):
        zenoh_config(zenoh_options(_zparse(argv)), env={})


def test_missing_zenoh_config_file(tmp_path: Path) -> None:
    with pytest.raises(ZenohConfigError, match="missing"):
        zenoh_config(zenoh_options(_zparse(["-c", str(tmp_path / "missing.json5")])), env={})


def test_keys() -> None:
    k = Keys("robot1/localmap")
    assert (k.scan, k.grid) == ("robot1/localmap/scan", "robot1/localmap/grid")
    assert k.status("mapper") == "robot1/localmap/status/mapper"
    assert k.alive("scanner") == "robot1/localmap/alive/scanner"
    for bad in ("", "/x", "x/", "a/*", "a b", "a/**"):
        with pytest.raises(ValueError):
            Keys(bad)


def test_rate_limited_log(caplog: pytest.LogCaptureFixture) -> None:
    now = [0.0]
    rl = RateLimitedLog(logging.getLogger("t"), interval=10.0, clock=lambda: now[0])
    with caplog.at_level(logging.WARNING, "t"):
        assert rl.log("a", logging.WARNING, "fault a")
        assert not rl.log("a", logging.WARNING, "fault a")
        assert rl.log("b", logging.WARNING, "fault b")
        now[0] = 11.0
        assert rl.log("a", logging.WARNING, "fault a")
    msgs = [r.getMessage() for r in caplog.records]
    assert msgs == ["fault a", "fault b", "fault a (+1 more since last report)"]


def test_positive_values_for_flags_and_settings() -> None:
    from common.settings import InvalidValue, positive

    assert positive("0.5") == 0.5
    for bad in ("0", "-1", "nan", "x"):
        with pytest.raises(InvalidValue, match="not a positive number"):
            positive(bad)
    assert issubclass(InvalidValue, ValueError)  # resolve() reports it with its source
    opts = (Option("period", positive, 1.0, "a period"),)
    p = argparse.ArgumentParser()
    add_options(p, opts)
    with pytest.raises(SettingsError, match="LOCALMAP_PERIOD: -2 is not a positive number"):
        resolve(p.parse_args([]), opts, section="s", env={"LOCALMAP_PERIOD": "-2"})


def test_log_lines_are_capped_and_escaped() -> None:
    import logging

    from common.lifecycle import LOG_LINE_MAX, OneLineFormatter

    fmt = OneLineFormatter("%(levelname)s %(message)s")
    rec = logging.LogRecord(
        "x", logging.WARNING, __file__, 1, "bad: %s", ("\x1b]52;c;x\x07" + "A" * 1_000_000,), None
    )
    line = fmt.format(rec)
    assert len(line) <= LOG_LINE_MAX
    assert "\x1b" not in line and "\x07" not in line and "\\x1b]52" in line
    assert line.endswith("more characters)")
    short = logging.LogRecord("x", logging.INFO, __file__, 1, "fine %d", (3,), None)
    assert fmt.format(short) == "INFO fine 3"


@pytest.mark.parametrize(
    ("toml", "words"),
    [
        ("mapper = 5\n", ["mapper must be a table"]),
        ('mapper = "x"\n', ["mapper must be a table"]),
        ("[mapper]\nwidth = [1, 2]\n", ["width", "expected one value"]),
        ("[mapper]\nwidth = 0\n", ["width", "0"]),
    ],
)
def test_settings_file_mistakes_name_the_file_and_key(
    tmp_path: Path, toml: str, words: list[str]
) -> None:
    from mapper_service.config import OPTIONS

    f = tmp_path / "s.toml"
    f.write_text(toml)
    ns = argparse.Namespace(settings=str(f))
    with pytest.raises(SettingsError) as e:
        resolve(ns, OPTIONS, section="mapper", env={})
    assert str(f) in str(e.value) and all(w in str(e.value) for w in words), str(e.value)


def test_a_settings_file_that_is_not_utf8_is_named(tmp_path: Path) -> None:
    f = tmp_path / "latin1.toml"
    f.write_bytes(b"prefix = '\xe9'\n")
    with pytest.raises(SettingsError, match="not UTF-8"):
        resolve(argparse.Namespace(settings=str(f)), (), section="mapper", env={})


def test_every_session_and_profile_has_room_for_a_grids_burst() -> None:
    """A grid's burst (grid, age layer, costmap, ROS 2 copies) fits the link's data queue:
    Zenoh's default of 2 batches drops its end whenever the sender is held up."""
    from common.zenoh_setup import TX_QUEUE, TX_QUEUE_BATCHES

    assert TX_QUEUE_BATCHES * 65_535 >= 700_000
    default = json.loads(zenoh_config(zenoh_options(_zparse([])), env={}).get_json(TX_QUEUE))
    assert default == TX_QUEUE_BATCHES
    config = Path(__file__).resolve().parents[2] / "config"
    profiles = sorted(config.rglob("*.json5"))
    assert len(profiles) >= 10
    for p in profiles:
        conf = zenoh_config(zenoh_options(_zparse(["-c", str(p)])), env={})
        assert json.loads(conf.get_json(TX_QUEUE)) == TX_QUEUE_BATCHES, p


def test_shared_memory_is_off_unless_a_flag_or_a_file_asks(tmp_path: Path) -> None:
    """Zenoh's shared memory maps a 16 MB pool per process and the pool of whoever forwards data
    that way (a stock router's), so a service's footprint would be the router's choice."""
    from common.zenoh_setup import SHARED_MEMORY

    def shm(argv: list[str]) -> bool:
        return bool(
            json.loads(zenoh_config(zenoh_options(_zparse(argv)), env={}).get_json(SHARED_MEMORY))
        )

    assert json.loads(zenoh.Config().get_json(SHARED_MEMORY)) is True  # zenoh's own default
    assert shm([]) is False
    assert shm(["-m", "client", "-e", "tcp/127.0.0.1:1"]) is False
    assert shm(["--shared-memory"]) is True
    asks = tmp_path / "shm.json5"
    asks.write_text("{ transport: { shared_memory: { enabled: true } } }")
    assert shm(["-c", str(asks)]) is True  # the file decides
    assert shm(["-c", str(asks), "--no-shared-memory"]) is False  # a flag over the file
    config = Path(__file__).resolve().parents[2] / "config"
    for p in sorted(config.rglob("*.json5")):
        if p.name != "ros2-bridge.json5":  # the bridge is zenoh-bridge-ros2dds's, not ours
            assert shm(["-c", str(p)]) is False, p
