"""Service settings: each declared once, as an :class:`Option` (or a field of a settings
dataclass made with :func:`setting`: name, parser, default, help, flags, environment
variables, TOML key in one place), and one function, :func:`resolve`, that takes each from its
command-line flag > environment > settings file > default, so every service behaves the same
way under systemd, compose and a shell."""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import ipaddress
import math
import os
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

from common import settings_file

ENV_PREFIX = "LOCALMAP_"
SETTINGS_ENV = "LOCALMAP_SETTINGS"
# The file's bounds and its error, where every caller of this module finds them.
MAX_SETTINGS_BYTES = settings_file.MAX_SETTINGS_BYTES
MAX_SETTINGS_DEPTH = settings_file.MAX_SETTINGS_DEPTH
SettingsError = settings_file.SettingsError


class InvalidValue(argparse.ArgumentTypeError, ValueError):
    """A bad value: argparse shows its message for a flag, :func:`resolve` for env or file."""


def positive(text: str) -> float:
    """A finite number greater than zero (seconds, rates, ...), for ``type=`` and
    :class:`Option`."""
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not 0 < v < math.inf:
        msg = f"{text} is not a positive number"
        raise InvalidValue(msg)
    return v


def finite(text: str) -> float:
    """Any finite number (metres, radians)."""
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not math.isfinite(v):
        msg = f"{text} is not a finite number"
        raise InvalidValue(msg)
    return v


def non_negative(text: str) -> float:
    v = finite(text)
    if v < 0:
        msg = f"{text} is negative"
        raise InvalidValue(msg)
    return v


def int_in(lo: int, hi: int, what: str = "") -> Callable[[str], int]:
    """A parser for a whole number in ``lo..hi``; ``what`` names the unit in the message."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            v = lo - 1
        if not lo <= v <= hi:
            unit = f" {what}" if what else ""
            msg = f"{text} is not a whole number in {lo}..{hi}{unit}"
            raise InvalidValue(msg)
        return v

    return parse


def matching(pattern: str, what: str) -> Callable[[str], str]:
    """A parser for a name that must match ``pattern`` whole (empty is allowed: the caller's
    default); ``what`` says what the name is, for the message."""
    rx = re.compile(pattern)

    def parse(text: str) -> str:
        if text and not rx.fullmatch(text):
            msg = f"{text!r} is not {what}"
            raise InvalidValue(msg)
        return text

    return parse


def choice(*names: str) -> Callable[[str], str]:
    """A parser for one of ``names`` (case-insensitive)."""

    def parse(text: str) -> str:
        t = text.strip().lower()
        if t not in names:
            msg = f"invalid choice {text!r}: use {', '.join(names)}"
            raise InvalidValue(msg)
        return t

    return parse


def tcp_port(text: str) -> int:
    """A TCP port to serve on; 0 asks the kernel for any free one."""
    try:
        v = int(text)
    except ValueError:
        v = -1
    if not 0 <= v <= 65535:
        msg = f"{text} is not a TCP port (0..65535; 0 = any free port)"
        raise InvalidValue(msg)
    return v


def in_range(lo: float, hi: float, unit: str, *, zero: bool = False) -> Callable[[str], float]:
    """A parser for a finite number in ``lo..hi`` (``unit`` names it in the message); with
    ``zero``, 0 passes too (it means "off" or "every one")."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            v = float("nan")
        if not (lo <= v <= hi or (zero and v == 0)):
            also = "0 or " if zero else ""
            msg = f"{text} is not {also}a number in {lo:g}..{hi:g} {unit}"
            raise InvalidValue(msg)
        return v

    return parse


MAX_ANGLE = 2 * math.pi  # one turn either way: beyond it an angle is a typo, not a heading


def angle(text: str) -> float:
    """An angle in radians, within ±2π."""
    v = finite(text)
    if not -MAX_ANGLE <= v <= MAX_ANGLE:
        msg = f"{text} rad is not within ±2π"
        raise InvalidValue(msg)
    return v


def bind_address(text: str) -> str:
    """An address to serve on: a host name, or an IP address written in full. ``0`` or
    ``127.1`` would bind what the C library makes of them (every interface for ``0``) while
    the messages show the short form, so they are refused."""
    t = text.strip()
    try:
        ipaddress.ip_address(t)
    except ValueError:
        numeric = re.fullmatch(r"[0-9.]+|[0-9a-fA-F:]*:[0-9a-fA-F:]*", t)
        if not t or numeric or not re.fullmatch(r"[\w.-]+", t):
            msg = f"{text!r} is not an IP address in full (e.g. 127.0.0.1, 0.0.0.0) or a host name"
            raise InvalidValue(msg) from None
    return t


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
    """One setting, declared once: ``name`` is the attribute and the TOML key (top level or in
    the command's ``[section]``), ``envs`` the environment variables that may set it (by
    default ``LOCALMAP_<NAME>``), ``flags`` its command-line spellings (``--name``).

    ``repeat``: the flag may be given again and again; the value is a tuple (a TOML array, or
    an environment value split at ``sep``). ``table`` reads a TOML table as the whole value
    (``[mapper.scanners.NAME]``). ``off_flags`` spell the switch's "no" (``--no-...``).
    """

    name: str
    type: Callable[[str], Any]
    default: Any
    help: str
    flags: tuple[str, ...] = ()
    metavar: str | None = None
    flag: bool = False  # a switch: ``--name`` sets True
    envs: tuple[str, ...] | None = None
    repeat: bool = False
    sep: str = ","
    table: Callable[[Mapping[str, Any], str], Any] | None = None
    off_flags: tuple[str, ...] = ()
    off_help: str = ""
    shown: str | None = None  # what --help calls the default, when not the default itself

    @property
    def env(self) -> str:
        return ENV_PREFIX + self.name.upper()

    @property
    def env_names(self) -> tuple[str, ...]:
        return (self.env,) if self.envs is None else self.envs

    @property
    def spellings(self) -> tuple[str, ...]:
        return self.flags or ("--" + self.name.replace("_", "-"),)

    def typed_default(self) -> Any:
        """Defaults written as text (``"all"``, ``"0.5"``) go through the option's parser too, so
        every caller sees one type whatever the value's source."""
        if isinstance(self.default, str) and self.type is not str and not self.flag:
            return self.type(self.default)
        return self.default

    def field(self) -> Any:
        """This option as the field of a settings dataclass (its default, and the option)."""
        return dataclasses.field(default=self.typed_default(), metadata={_OPTION: self})


_OPTION = "localmap.option"
T = TypeVar("T")


# Shared by every service that logs a status line.
STATUS_EVERY = Option(
    "status_every",
    in_range(0.1, 86400, "s"),
    10.0,
    "seconds between one-line status logs",
    metavar="S",
)


def setting(
    default: Any,
    help: str,
    *,
    parse: Callable[[str], Any] = str,
    **more: Any,
) -> Any:
    """A field of a settings dataclass that is also its option (named after the field): the one
    place its default, parser, help, flags and environment are written."""
    return Option("", parse, default, help, **more).field()


def setting_from(
    owner: Any, name: str, help: str, parse: Callable[[str], Any], metavar: str, **more: Any
) -> Any:
    """A :func:`setting` whose default is parameter ``name`` of ``owner`` (:func:`default_of`):
    for an option of a lower layer's number, written there only."""
    return setting(default_of(owner, name), help, parse=parse, metavar=metavar, **more)


def options_of(cls: type) -> tuple[Option, ...]:
    """The options a settings dataclass declares, in field order."""
    out = []
    for f in dataclasses.fields(cls):
        o = f.metadata.get(_OPTION)
        if o is not None:
            out.append(dataclasses.replace(o, name=f.name) if not o.name else o)
    return tuple(out)


def settings_of(cls: type[T], values: Mapping[str, Any], **derived: Any) -> T:
    """An instance of the settings dataclass ``cls`` from resolved ``values`` (its declared
    options, by option name: a field may carry an option named otherwise, ``port`` holding
    ``http_port``), plus the ``derived`` fields the caller computed."""
    given = {}
    declared: Any = cls  # a dataclass, which type[T] cannot say
    for f in dataclasses.fields(declared):
        o = f.metadata.get(_OPTION)
        key = (o.name or f.name) if o is not None else None
        if key is not None and key in values:
            given[f.name] = values[key]
    return cls(**{**given, **derived})


def default_of(owner: Any, name: str) -> Any:
    """The default of parameter ``name`` of a dataclass or a callable: for an option whose
    default belongs to a lower layer, so the number is written there only."""
    if dataclasses.is_dataclass(owner):
        for f in dataclasses.fields(owner):
            if f.name == name and f.default is not dataclasses.MISSING:
                return f.default
    else:
        p = inspect.signature(owner).parameters.get(name)
        if p is not None and p.default is not inspect.Parameter.empty:
            return p.default
    msg = f"{owner!r} has no default for {name}"
    raise LookupError(msg)


def add_options(
    parser: argparse.ArgumentParser,
    options: Sequence[Option],
    *,
    title: str | None = None,
    settings_file: bool = True,
) -> None:
    base: Any = parser.add_argument_group(title) if title else parser
    for o in options:
        g = base.add_mutually_exclusive_group() if o.off_flags else base
        envs = "/".join(o.env_names)
        where = f"env {envs}; " if envs else ""
        if o.shown is not None:
            shown: Any = o.shown
        else:
            shown = "none" if o.default in ("", None, ()) else ("off" if o.flag else o.default)
        if shown == "none" and "default" in o.help:  # the help says what applies instead
            text = f"{o.help} ({where.removesuffix('; ')})" if where else o.help
        else:
            text = f"{o.help} ({where}default: {shown})"
        if o.flag:
            g.add_argument(*o.spellings, dest=o.name, action="store_true", default=None, help=text)
            if o.off_flags:
                g.add_argument(
                    *o.off_flags, dest=o.name, action="store_false", default=None, help=o.off_help
                )
        else:
            action = "append" if o.repeat else "store"
            g.add_argument(
                *o.spellings, dest=o.name, action=action, default=None, metavar=o.metavar, help=text
            )
    if settings_file:
        parser.add_argument(
            "--settings",
            metavar="FILE",
            default=None,
            help=f"TOML settings file (env {SETTINGS_ENV}; at most {MAX_SETTINGS_BYTES >> 20} MiB)",
        )


def _file_values(path: str, options: Sequence[Option], section: str) -> dict[str, Any]:
    doc = settings_file.read_settings(path)
    tabled = {o.name for o in options if o.table is not None}
    table = {k: v for k, v in doc.items() if not isinstance(v, dict) or k in tabled}
    own = doc.get(section, {})
    if not isinstance(own, dict):
        msg = f"settings file {path}: {section} must be a table ([{section}]), not {own!r}"
        raise SettingsError(msg)
    known = {o.name for o in options}
    typos = sorted(
        k for k, v in own.items() if k not in known and (not isinstance(v, dict) or k in tabled)
    )
    if typos:
        msg = (
            f"settings file {path}: [{section}] has no setting {typos[0]!r} "
            f"(its settings: {', '.join(sorted(known)) or 'none'})"
        )
        raise SettingsError(msg)
    table.update(own)
    return table


def _one(o: Option, source: str, raw: Any) -> Any:
    """One value of option ``o`` given as ``raw`` (a flag's text, an env value, a TOML value)."""
    if isinstance(raw, (list, dict)):
        msg = f"{source}: expected one value, not {type(raw).__name__} {raw!r}"
        raise SettingsError(msg)
    if isinstance(raw, bool) and not o.flag:
        msg = f"{source}: expected a string or a number, not {str(raw).lower()}"
        raise SettingsError(msg)
    try:
        if o.flag:
            return raw if isinstance(raw, bool) else parse_bool(str(raw))
        return o.type(str(raw))
    except (ValueError, TypeError) as e:
        msg = f"{source}: {e}"
        raise SettingsError(msg) from None


def _value(o: Option, source: str, raw: Any, *, from_env: bool) -> Any:
    if o.table is not None and isinstance(raw, dict):
        try:
            return o.table(raw, source)
        except (ValueError, TypeError) as e:
            raise SettingsError(str(e)) from None
    if not o.repeat:
        return _one(o, source, raw)
    if from_env:
        raw = [t for t in str(raw).split(o.sep) if t.strip()]
    elif not isinstance(raw, list):
        raw = [raw]
    return tuple(_one(o, source, r) for r in raw)


def resolve(
    ns: argparse.Namespace,
    options: Sequence[Option],
    *,
    section: str,
    env: Mapping[str, str] = os.environ,
) -> dict[str, Any]:
    """Every option's value: flag, then its environment variable(s), then the settings file
    (``[section]`` over the top level), then default.

    The settings file may hold shared keys at top level and per-service keys in ``[section]``.
    """
    path = getattr(ns, "settings", None) or env.get(SETTINGS_ENV)
    table = _file_values(path, options, section) if path else {}
    out: dict[str, Any] = {}
    for o in options:
        flag_value = getattr(ns, o.name, None)
        name = next((e for e in o.env_names if e in env), None)
        if flag_value is not None:
            source, raw, from_env = o.spellings[-1], flag_value, False
        elif name is not None:
            source, raw, from_env = name, env[name], True
        elif o.name in table:
            source, raw, from_env = f"{path} {o.name}", table[o.name], False
        else:
            out[o.name] = o.typed_default()
            continue
        out[o.name] = _value(o, source, raw, from_env=from_env)
    return out
