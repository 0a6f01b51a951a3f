"""Every setting is declared once: each command's declared options show in its ``--help``, and a
value given by flag, by environment variable, at the settings file's top level and in the
command's ``[section]`` resolves to the same typed value through the one :func:`resolve`. The
default numbers of the declared settings are written once in the source."""

from __future__ import annotations

import argparse
import ast
import dataclasses
import importlib
import json
import math
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from common.cli import Command
from common.settings import (
    Option,
    SettingsError,
    options_of,
    resolve,
    settings_of,
)
from localmap.__main__ import COMMANDS

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("common", "scanner_service", "mapper_service", "localmap")


def _commands() -> list[Command]:
    out = []
    for module, _ in COMMANDS.values():
        command = getattr(importlib.import_module(module), "COMMAND", None)
        assert isinstance(command, Command), f"{module} declares no COMMAND"
        out.append(command)
    return out


CASES = [pytest.param(c, o, id=f"{c.section}.{o.name}") for c in _commands() for o in c.all_options]

# Values for the settings whose parser takes none of the generic candidates below; a new
# setting the candidates do not fit fails test_every_setting_has_an_example until added here.
EXAMPLES = {
    "log_level": "debug",
    "ros2": "both",
    "values": "ros",
    "footprint": "0,0,1,1",
    "no_echo_codes": "0,1",
    "echo": "strongest",
    "scanners": "front=0.2,0,0",
    "pose": "1,2,30",
    "bad_char_scans": "2,3",
    "initial_state": "streaming",
    "drive": "spin",
    "mode": "peer",
    "connect": "tcp/127.0.0.1:1",
    "listen": "tcp/127.0.0.1:0",
    "cfg": "transport/link/tx/lease:2000",
    "firmware": "3.1.04(02/Aug./2007)",
    "model": "UST-10LX",
    "tcp": "127.0.0.1:0",
    "allow_origin": "https://studio.example",
    "shadow_mode": "laser_filters",
}
CANDIDATES = ("example", "2", "0.5", "7", "19200")


def _example(o: Option) -> str | None:
    """A text the option's parser takes, giving a value other than its default."""
    for text in (EXAMPLES.get(o.name), *CANDIDATES):
        if text is None:
            continue
        try:
            value = o.type(text)
        except (ValueError, TypeError):
            continue
        if value != o.typed_default():
            return text
    return None


def _parser(c: Command) -> argparse.ArgumentParser:
    return dataclasses.replace(c, arguments=None).parser()  # no positional files needed


def _expected(o: Option, text: str) -> Any:
    if o.flag:
        return True
    return (o.type(text),) if o.repeat else o.type(text)


def _toml_value(o: Option, text: str) -> str:
    return "true" if o.flag else json.dumps(text)


@pytest.mark.parametrize(("command", "option"), CASES)
def test_every_setting_has_an_example(command: Command, option: Option) -> None:
    assert option.flag or _example(option) is not None, f"add {option.name!r} to EXAMPLES"


@pytest.mark.parametrize(("command", "option"), CASES)
def test_each_setting_is_in_help_and_resolves_from_every_source(
    command: Command, option: Option, tmp_path: Path
) -> None:
    parser = _parser(command)
    text = " ".join(parser.format_help().split())
    for spelling in option.spellings:
        assert spelling in text, (spelling, command.prog)
    for env in option.env_names:
        assert env in text, (env, command.prog)
    example = "true" if option.flag else _example(option)
    assert example is not None
    want = _expected(option, example)
    opts, section = command.all_options, command.section

    argv = [option.spellings[0]] + ([] if option.flag else [example])
    assert resolve(parser.parse_args(argv), opts, section=section, env={})[option.name] == want
    untouched = resolve(parser.parse_args([]), opts, section=section, env={})[option.name]
    assert untouched == option.typed_default() != want
    for env in option.env_names:
        got = resolve(parser.parse_args([]), opts, section=section, env={env: example})
        assert got[option.name] == want, env
    line = f"{option.name} = {_toml_value(option, example)}\n"
    for doc in (line, f"[{section}]\n{line}"):
        f = tmp_path / "s.toml"
        f.write_text(doc)
        got = resolve(parser.parse_args(["--settings", str(f)]), opts, section=section, env={})
        assert got[option.name] == want, doc


def test_a_flag_beats_the_environment_beats_the_file(tmp_path: Path) -> None:
    from scanner_service.__main__ import COMMAND

    parser, opts = _parser(COMMAND), COMMAND.all_options
    f = tmp_path / "s.toml"
    f.write_text('connect = ["tcp/10.0.0.1:7447"]\n[scanner]\nbaudrate = 19200\n')
    ns = parser.parse_args(["--settings", str(f)])
    got = resolve(ns, opts, section="scanner", env={})
    assert got["baudrate"] == 19200 and got["connect"] == ("tcp/10.0.0.1:7447",)
    env = {"LOCALMAP_BAUDRATE": "38400", "LOCALMAP_CONNECT": "tcp/a:1,tcp/b:2"}
    got = resolve(ns, opts, section="scanner", env=env)
    assert got["baudrate"] == 38400 and got["connect"] == ("tcp/a:1", "tcp/b:2")
    ns = parser.parse_args(["--settings", str(f), "--baudrate", "57600", "-e", "tcp/c:3"])
    got = resolve(ns, opts, section="scanner", env=env)
    assert got["baudrate"] == 57600 and got["connect"] == ("tcp/c:3",)


def test_zenoh_config_keeps_its_own_variable() -> None:
    from localmap.overview.__main__ import COMMAND

    ns = _parser(COMMAND).parse_args([])
    got = resolve(ns, COMMAND.all_options, section="status", env={"ZENOH_CONFIG": "z.json5"})
    assert got["zenoh_config"] == "z.json5"


def test_the_mapper_scanners_come_from_the_one_resolve(tmp_path: Path) -> None:
    from mapper_service.__main__ import COMMAND
    from mapper_service.config import settings_from

    f = tmp_path / "robot.toml"
    f.write_text("[mapper.scanners.front]\nx = 0.2\n[mapper.scanners.rear]\nyaw = 3.1\n")
    ns = _parser(COMMAND).parse_args(["--settings", str(f)])
    settings = settings_from(resolve(ns, COMMAND.all_options, section="mapper", env={}))
    assert [(m.name, m.pose.x, m.pose.yaw) for m in settings.scanners] == [
        ("front", 0.2, 0.0),
        ("rear", 0.0, 3.1),
    ]
    f.write_text("[mapper.scanners.rear]\nyaw = 1e300\n")
    with pytest.raises(SettingsError, match="yaw"):
        resolve(ns, COMMAND.all_options, section="mapper", env={})


def test_the_services_settings_objects_are_their_declarations() -> None:
    from localmap.viewer.__main__ import COMMAND as VIEWER
    from localmap.viewer.server import ViewerServing
    from mapper_service.__main__ import COMMAND as MAPPER
    from mapper_service.config import MapperSettings
    from scanner_service.__main__ import COMMAND as SCANNER
    from scanner_service.service import ScannerSettings

    for cls, command in ((ScannerSettings, SCANNER), (MapperSettings, MAPPER)):
        own = options_of(cls)
        assert own and all(o in command.options for o in own), cls
        defaults = {f.name: f.default for f in dataclasses.fields(cls)}
        assert all(defaults[o.name] == o.typed_default() for o in own), cls
    # A field may hold an option of another name: the viewer's port is --http-port.
    parser = _parser(VIEWER)
    ns = parser.parse_args(["--http-port", "8080", "--allow-host", "robot.local"])
    values = resolve(ns, VIEWER.all_options, section="viewer", env={"LOCALMAP_BIND": "::1"})
    serving = settings_of(ViewerServing, values)
    assert (serving.bind, serving.port, serving.allow_hosts) == ("::1", 8080, ("robot.local",))
    assert (
        settings_of(
            ViewerServing,
            resolve(parser.parse_args([]), VIEWER.all_options, section="viewer", env={}),
        )
        == ViewerServing()
    )


# --- every default once -----------------------------------------------------------------------


def _sources() -> Iterator[tuple[Path, ast.Module]]:
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            yield path, ast.parse(path.read_text(encoding="utf-8"))


def _number(node: ast.AST | None) -> float | None:
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
        inner = _number(node.operand)
        return None if inner is None else -inner
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)):
        return None if isinstance(node.value, bool) else float(node.value)
    return None


def _default_literals(tree: ast.Module) -> Iterator[tuple[str, float]]:
    """(setting name, number) for each number written as a default: an Option's, a
    setting()'s, a dataclass field's, a parameter's, an argparse ``default=``."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            name = getattr(node.func, "id", getattr(node.func, "attr", ""))
            first = node.args[0] if node.args else None
            v = _number(node.args[2]) if name == "Option" and len(node.args) >= 3 else None
            if isinstance(first, ast.Constant) and v is not None:
                yield str(first.value), v
            if name == "add_argument" and node.args and isinstance(node.args[0], ast.Constant):
                for kw in node.keywords:
                    if kw.arg == "default" and (v := _number(kw.value)) is not None:
                        yield str(node.args[0].value).lstrip("-").replace("-", "_"), v
        elif isinstance(node, ast.ClassDef):
            for item in node.body:
                if isinstance(item, ast.AnnAssign) and isinstance(item.target, ast.Name):
                    value = item.value
                    if isinstance(value, ast.Call) and getattr(value.func, "id", "") == "setting":
                        value = value.args[0] if value.args else None
                    if (v := _number(value)) is not None:
                        yield item.target.id, v
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            a = node.args
            positional = [*a.posonlyargs, *a.args]
            pairs = list(
                zip(positional[len(positional) - len(a.defaults) :], a.defaults, strict=True)
            )
            pairs += [
                (k, d) for k, d in zip(a.kwonlyargs, a.kw_defaults, strict=True) if d is not None
            ]
            for arg, default in pairs:
                if (v := _number(default)) is not None:
                    yield arg.arg, v


def _declared_numbers() -> dict[str, float]:
    out: dict[str, float] = {}
    for c in _commands():
        for o in c.all_options:
            d = o.typed_default()
            if type(d) in (int, float) and math.isfinite(d) and d not in (0, 1):
                out[o.name] = float(d)
    return out


def test_each_default_number_is_written_once() -> None:
    declared = _declared_numbers()
    assert {"baudrate", "status_every", "http_port", "foxglove_port", "width"} <= set(declared)
    found: dict[tuple[str, float], list[str]] = {}
    for path, tree in _sources():
        for name, value in _default_literals(tree):
            found.setdefault((name, value), []).append(str(path.relative_to(ROOT)))
    for name, value in declared.items():
        where = found.get((name, value), [])
        assert len(where) <= 1, f"the default {value:g} of {name} is written in {where}"


# Numbers that are not defaults although they equal one (a table of the device's rates).
NOT_DEFAULTS = {("scanner_service/emulator/config.py", 115200.0)}


def test_distinctive_default_numbers_appear_once_in_the_source() -> None:
    """A default such as 115200 or 8765 written anywhere else (a second dataclass under another
    field name, a literal in a call) is a second declaration."""
    settings_of_value = Counter(v for v in _declared_numbers().values() if abs(v) >= 100)
    wanted = set(settings_of_value)
    assert {115200.0, 8765.0, 8766.0} <= wanted
    seen: dict[float, list[str]] = {}
    for path, tree in _sources():
        rel = str(path.relative_to(ROOT))
        for node in ast.walk(tree):
            v = _number(node)
            if v in wanted and (rel, v) not in NOT_DEFAULTS and isinstance(node, ast.Constant):
                seen.setdefault(v, []).append(rel)
    for v in wanted:  # once per setting of that default (the grid's width and height: 300)
        assert len(seen.get(v, [])) == settings_of_value[v], f"{v:g} is written in {seen.get(v)}"
