"""Service settings: one function resolves command-line flag > environment > settings file >
default, so every service behaves the same way under systemd, compose and a shell."""

from __future__ import annotations

import argparse
import os
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ENV_PREFIX = "LOCALMAP_"
SETTINGS_ENV = "LOCALMAP_SETTINGS"


class SettingsError(ValueError):
    """A setting has a value the service cannot use."""


class InvalidValue(argparse.ArgumentTypeError, ValueError):
    """A bad value: argparse shows its message for a flag, :func:`resolve` for env or file."""


def positive(text: str) -> float:
    """A number greater than zero (seconds, rates, ...), for ``type=`` and :class:`Option`."""
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not v > 0:
        msg = f"{text} is not a positive number"
        raise InvalidValue(msg)
    return v


def parse_bool(text: str) -> bool:
    t = text.strip().lower()
    if t in ("1", "true", "yes", "on"):
        return True
    if t in ("0", "false", "no", "off"):
        return False
    msg = f"{text!r} is not a boolean (use true/false)"
    raise ValueError(msg)


@dataclass(frozen=True, slots=True)
class Option:
    """One setting. ``name`` is the attribute, the TOML key, and (upper-cased) the env suffix."""

    name: str
    type: Callable[[str], Any]
    default: Any
    help: str
    flags: tuple[str, ...] = ()
    metavar: str | None = None
    flag: bool = False  # a switch: ``--name`` sets True

    @property
    def env(self) -> str:
        return ENV_PREFIX + self.name.upper()


def add_options(parser: argparse.ArgumentParser, options: Sequence[Option]) -> None:
    for o in options:
        flags = o.flags or ("--" + o.name.replace("_", "-"),)
        text = f"{o.help} (env {o.env}; default: {o.default})"
        if o.flag:
            parser.add_argument(*flags, dest=o.name, action="store_true", default=None, help=text)
        else:
            parser.add_argument(*flags, dest=o.name, default=None, metavar=o.metavar, help=text)
    parser.add_argument(
        "--settings",
        metavar="FILE",
        default=None,
        help=f"TOML settings file (env {SETTINGS_ENV})",
    )


def resolve(
    ns: argparse.Namespace,
    options: Sequence[Option],
    *,
    section: str,
    env: Mapping[str, str] = os.environ,
) -> dict[str, Any]:
    """Every option's value: flag, then ``LOCALMAP_<NAME>``, then the settings file, then default.

    The settings file may hold shared keys at top level and per-service keys in ``[section]``.
    """
    table: dict[str, Any] = {}
    path = getattr(ns, "settings", None) or env.get(SETTINGS_ENV)
    if path:
        try:
            doc = tomllib.loads(Path(path).read_text())
        except (OSError, tomllib.TOMLDecodeError) as e:
            msg = f"settings file {path}: {e}"
            raise SettingsError(msg) from None
        table = {k: v for k, v in doc.items() if not isinstance(v, dict)}
        table.update(doc.get(section, {}))
    out: dict[str, Any] = {}
    for o in options:
        flag_value = getattr(ns, o.name, None)
        if flag_value is not None:
            source, raw = "--" + o.name.replace("_", "-"), flag_value
        elif o.env in env:
            source, raw = o.env, env[o.env]
        elif o.name in table:
            source, raw = f"{path} {o.name}", table[o.name]
        else:
            out[o.name] = o.default
            continue
        try:
            if o.flag:
                out[o.name] = raw if isinstance(raw, bool) else parse_bool(str(raw))
            else:
                out[o.name] = o.type(str(raw))
        except (ValueError, TypeError) as e:
            msg = f"{source}: {e}"
            raise SettingsError(msg) from None
    return out
