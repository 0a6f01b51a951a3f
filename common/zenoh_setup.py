"""The Zenoh flags every service takes, declared as settings (:func:`zenoh_settings`), and the
one function that turns them into a ``zenoh.Config``. Flag names match zenoh-python's examples,
so users already know them."""

from __future__ import annotations

import argparse
import json
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import zenoh

from common.settings import SETTINGS_ENV, Option, add_options, choice, resolve

MODES = ("peer", "client", "router")
# The rendezvous every service and tool uses when given no Zenoh flags and no config file: a
# router on this machine, on Zenoh's port, the convention rmw_zenoh follows too. As rmw_zenoh's
# sessions do, each is a peer of it that listens on a loopback port of its own: the router
# tells the peers about each other (gossip) and they connect directly, so data goes from
# process to process in one hop; the router carries data only for those that cannot (clients).
LOOPBACK = "127.0.0.1"
ROUTER_PORT = 7447  # Zenoh's (and rmw_zenoh's) router port
DEFAULT_ROUTER = f"tcp/{LOOPBACK}:{ROUTER_PORT}"
# Where a peer or router listens when no -l flag or file says: this machine only.
LOOPBACK_LISTEN = f"tcp/{LOOPBACK}:0"
COMPRESSION = "transport/unicast/compression/enabled"
# Zenoh's shared memory, off unless --shared-memory or a config file asks: with it, a session
# copies every message above 3 kB into a 16 MB pool of its own (~27 MB of resident memory per
# process, on a board with 512 MB for everything), and maps the pool of every peer or router that
# forwards it data that way (a stock router's: +19 MB in the mapper). Our payloads (7 kB scans,
# 90 kB grids) cross loopback TCP in well under a millisecond.
SHARED_MEMORY = "transport/shared_memory/enabled"
SHM_COPIES = "transport/shared_memory/transport_optimization/enabled"
# Zenoh queues 2 batches of 64 kB per link for data, and drops what does not fit within 1 ms
# (50 ms for a fragmented message) under the drop policy our publishers use. A grid's burst (the
# grid, its age layer, its costmap and their ROS 2 copies: up to ~700 kB) does not fit, so its
# end was dropped whenever the sending thread was held up, as on a busy board: 16 batches (1 MB
# at most, allocated only when used) hold it. A link that really is too slow still drops.
TX_QUEUE = "transport/link/tx/queue/size/data"
TX_QUEUE_BATCHES = 16


class ZenohConfigError(ValueError):
    """The Zenoh flags or config file are not usable."""


@dataclass(frozen=True, slots=True)
class ZenohOptions:
    mode: str | None = None
    connect: Sequence[str] = ()
    listen: Sequence[str] = ()
    config: str | None = None
    multicast_scouting: bool | None = None
    cfg: Sequence[str] = field(default_factory=tuple)
    shared_memory: bool | None = None

    def is_default(self, env: Mapping[str, str] = os.environ) -> bool:
        """No mode, endpoint or config file given: the local rendezvous applies."""
        return not (
            self.mode or self.connect or self.listen or self.config or env.get("ZENOH_CONFIG")
        )

    def describe(self, env: Mapping[str, str] = os.environ) -> str:
        """Where this session goes, for messages: ``peer of tcp/127.0.0.1:7447``."""
        if self.is_default(env):
            return f"peer of {DEFAULT_ROUTER}"
        path = self.config or env.get("ZENOH_CONFIG")
        parts = [self.mode or ("as in " + path if path else "peer")]
        if self.connect:
            parts.append("connecting to " + ", ".join(self.connect))
        if self.listen:
            parts.append("listening on " + ", ".join(self.listen))
        return " ".join(parts)

    def check(self) -> None:
        """Raise :class:`ZenohConfigError` now if these options cannot make a config."""
        zenoh_config(self)


DEFAULT_MODE = f"peer, connecting to the router at {DEFAULT_ROUTER} unless -e or -l"


def _endpoint(text: str) -> str:
    return text.strip()


def zenoh_settings(default_mode: str = DEFAULT_MODE) -> tuple[Option, ...]:
    """The Zenoh flags, declared like every other setting (``LOCALMAP_MODE``, a ``connect``
    array in the settings file, ...); ``default_mode`` is what ``-m``'s help calls the
    default. ``-c`` also reads ``ZENOH_CONFIG``, as zenoh's own tools do."""
    return (
        Option(
            "mode",
            choice(*MODES),
            None,
            "session mode",
            flags=("-m", "--mode"),
            metavar="{" + ",".join(MODES) + "}",
            shown=default_mode,
        ),
        Option(
            "connect",
            _endpoint,
            (),
            "endpoint to connect to, e.g. tcp/192.168.1.10:7447 (repeatable; ',' between "
            "endpoints in the environment)",
            flags=("-e", "--connect"),
            metavar="ENDPOINT",
            repeat=True,
        ),
        Option(
            "listen",
            _endpoint,
            (),
            "endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable; a peer or router "
            "listens on 127.0.0.1 only unless told)",
            flags=("-l", "--listen"),
            metavar="ENDPOINT",
            repeat=True,
        ),
        Option(
            "zenoh_config",
            str,
            None,
            "Zenoh JSON5 config file",
            flags=("-c", "--config"),
            metavar="FILE",
            envs=("LOCALMAP_ZENOH_CONFIG", "ZENOH_CONFIG"),
        ),
        Option(
            "multicast_scouting",
            str,
            None,
            "look for peers and routers by UDP multicast on the LAN",
            flag=True,
            shown="off unless a config file turns it on",
            off_flags=("--no-multicast-scouting",),
            off_help="do not look for peers and routers by UDP multicast (the default)",
        ),
        Option(
            "shared_memory",
            str,
            None,
            "use Zenoh's shared memory: a pool of 16 MB per process for messages above 3 kB, "
            "and the pools of the peers and routers that send it data that way",
            flag=True,
            shown="off unless a config file turns it on",
            off_flags=("--no-shared-memory",),
            off_help="no Zenoh shared memory at all (the default): each process's memory is its "
            "own, whatever the router's configuration",
        ),
        Option(
            "cfg",
            str,
            (),
            "set any Zenoh config key to a JSON5 value, e.g. 'transport/link/tx/lease:2000' "
            "(repeatable; a cfg array in the settings file)",
            metavar="KEY:VALUE",
            envs=(),
            repeat=True,
        ),
    )


ZENOH_SETTINGS = zenoh_settings()


def zenoh_from(values: Mapping[str, Any]) -> ZenohOptions:
    """The session options the resolved Zenoh settings describe."""
    return ZenohOptions(
        mode=values["mode"],
        connect=tuple(values["connect"]),
        listen=tuple(values["listen"]),
        config=values["zenoh_config"],
        multicast_scouting=values["multicast_scouting"],
        cfg=tuple(values["cfg"]),
        shared_memory=values["shared_memory"],
    )


def add_zenoh_arguments(parser: argparse.ArgumentParser, default_mode: str = DEFAULT_MODE) -> None:
    """The Zenoh flags alone, for a script that has no settings of its own."""
    add_options(parser, zenoh_settings(default_mode), title="Zenoh", settings_file=False)


def zenoh_options(ns: argparse.Namespace, env: Mapping[str, str] = os.environ) -> ZenohOptions:
    """The flags of :func:`add_zenoh_arguments` over the environment (no settings file)."""
    no_file = {k: v for k, v in env.items() if k != SETTINGS_ENV}
    bare = argparse.Namespace(**{**vars(ns), "settings": None})
    return zenoh_from(resolve(bare, ZENOH_SETTINGS, section="zenoh", env=no_file))


def zenoh_config(opts: ZenohOptions, env: Mapping[str, str] = os.environ) -> zenoh.Config:
    """Build the session config: the file first, then every flag on top of it."""
    path = opts.config or env.get("ZENOH_CONFIG")
    try:
        conf = zenoh.Config.from_file(path) if path else zenoh.Config()
    except Exception as e:
        msg = f"Zenoh config {path}: {one_line(e)}"
        raise ZenohConfigError(msg) from None
    if conf.get_json("connect/retry") == "null":  # the file did not choose: reconnect quickly
        conf.insert_json5(
            "connect/retry",
            '{"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}',
        )
    items: list[tuple[str, str]] = []
    if opts.is_default(env):
        items.append(("mode", json.dumps("peer")))
        items.append(("connect/endpoints", json.dumps([DEFAULT_ROUTER])))
        # Open fails at once when the router is not there (as a client's does): the caller
        # says so and tries again, rather than a peer alone that nobody finds.
        items.append(("connect/timeout_ms", "0"))
        items.append(("connect/exit_on_failure", "true"))
        items.append(("scouting/gossip/enabled", "true"))
    if opts.mode:
        items.append(("mode", json.dumps(opts.mode)))
    if not path:
        # Nothing scouts a network or listens beyond this machine unless a flag or file asks.
        if opts.multicast_scouting is None:
            items.append(("scouting/multicast/enabled", "false"))
        mode = opts.mode or "peer"  # zenoh's default, and the rendezvous's
        if mode in ("peer", "router") and not opts.listen:
            items.append(("listen/endpoints", json.dumps([LOOPBACK_LISTEN])))
        # LZ4 on the links this end opens, as in every shipped profile: a grid across boards
        # costs ~6 kB instead of 90 (used only where the other end enables it too).
        items.append((COMPRESSION, "true"))
        if opts.shared_memory is None:
            items.append((SHARED_MEMORY, "false"))
        items.append((TX_QUEUE, str(TX_QUEUE_BATCHES)))
    for name, eps in (("connect", opts.connect), ("listen", opts.listen)):
        for ep in eps:
            if "/" not in ep:
                msg = f"--{name} {ep!r}: an endpoint looks like tcp/127.0.0.1:7447"
                raise ZenohConfigError(msg)
        if eps:
            items.append((f"{name}/endpoints", json.dumps(list(eps))))
    if opts.multicast_scouting is not None:
        items.append(("scouting/multicast/enabled", json.dumps(opts.multicast_scouting)))
    if opts.shared_memory is not None:
        items.append((SHARED_MEMORY, json.dumps(opts.shared_memory)))
    for kv in opts.cfg:
        key, sep, value = kv.partition(":")
        if not sep or not key:
            msg = f"--cfg {kv!r}: expected KEY:VALUE"
            raise ZenohConfigError(msg)
        items.append((key, value))
    for key, value in items:
        try:
            conf.insert_json5(key, value)
        except Exception as e:
            msg = f"Zenoh config {key}={value}: {one_line(e)}"
            raise ZenohConfigError(msg) from None
    return conf


class RouterUnreachable(ConnectionError):
    """A client session found no router at any of its endpoints (yet)."""

    def __init__(self, endpoints: Sequence[str], detail: str) -> None:
        super().__init__(f"no Zenoh router at {', '.join(endpoints) or '?'}: {detail}")
        self.endpoints = tuple(endpoints)


def open_session(opts: ZenohOptions) -> zenoh.Session:
    """Open the session once; a client that reaches no router raises :class:`RouterUnreachable`
    (the caller may wait and try again), anything else :class:`ZenohConfigError`."""
    conf = zenoh_config(opts)
    try:
        return zenoh.open(conf)
    except Exception as e:
        if opts.is_default() or json.loads(conf.get_json("mode") or "null") == "client":
            endpoints = json.loads(conf.get_json("connect/endpoints") or "[]")
            raise RouterUnreachable(endpoints, one_line(e)) from None
        msg = f"cannot open Zenoh session: {one_line(e)}"
        raise ZenohConfigError(msg) from None


_RUST_LOCATION = re.compile(r"\s+at \S+\.rs:\d+\.?")
# serde's debug form of a JSON5 error, and of a bare string, as zenoh passes them on
_SERDE_MESSAGE = re.compile(
    r'Message \{ msg: "(.*?)", location: (?:Some\(Location \{ line: (\d+), column: (\d+) \}\)|None)'
)
_SERDE_STR = re.compile(r'^Str\("(.*)"\)$')
_PEST_AT = re.compile(r"^\s*--> (\d+):(\d+)$")  # a JSON5 syntax error: where, then "= what"


def one_line(e: BaseException) -> str:
    """An error from zenoh as one readable line: no Rust source locations, no serde or pest
    debug forms (a JSON5 error becomes its message and its line and column)."""
    lines = [_RUST_LOCATION.sub("", t).rstrip() for t in str(e).strip().splitlines()]
    if not lines:
        return type(e).__name__
    at = _PEST_AT.match(lines[0])
    if at:
        what = next((t.strip()[2:] for t in lines if t.strip().startswith("= ")), "syntax error")
        return f"{what} (line {at.group(1)}, column {at.group(2)})"
    line = lines[0]
    serde = _SERDE_MESSAGE.search(line)
    if serde:
        msg, row, col = serde.groups()
        return f"{msg} (line {row}, column {col})" if row else msg
    plain = _SERDE_STR.match(line)
    return plain.group(1) if plain else line
