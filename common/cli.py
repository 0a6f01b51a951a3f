"""The one shape of every localmap command: parse, resolve, log, open Zenoh, run, exit.

Each ``__main__`` declares a :class:`Command` (its options, and a hook for the few arguments
that are not settings, such as a file name) and hands :func:`run` a body. The shell does the
rest the same way for every service and tool:

- its settings, the shared Zenoh flags among them, each declared once (an
  :class:`~common.settings.Option`, or a field of a settings dataclass), resolved flag >
  ``LOCALMAP_*`` env > the ``--settings`` TOML file > default, every value parsed to its type
  once;
- logging on stderr, one line per event;
- SIGINT/SIGTERM set :attr:`Invocation.stop` (a second one interrupts);
- exit codes: 2 for bad input (flags, environment, settings file, Zenoh config), with one line
  naming what is wrong; 1 for a runtime failure (:class:`Failed`, a Zenoh session that cannot
  open), also one line; otherwise what the body returns.
"""

from __future__ import annotations

import argparse
import logging
import re
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NoReturn

import zenoh

from common.keys import DEFAULT_PREFIX, Keys
from common.lifecycle import setup_logging, stop_on_signals
from common.settings import Option, SettingsError, add_options, choice, resolve
from common.zenoh_setup import (
    DEFAULT_MODE,
    RouterUnreachable,
    ZenohConfigError,
    ZenohOptions,
    open_session,
    zenoh_from,
    zenoh_settings,
)

LOG_LEVELS = ("debug", "info", "warning", "error")
USAGE = 2  # bad flags, environment, settings file or Zenoh configuration
FAILURE = 1  # the command could not do its job
ROUTER_RETRY_S = 0.5  # between tries to reach the router (zenoh's own retry starts at 0.25 s)
HOW_TO_ROUTER = "start one with 'localmap router', or run 'localmap demo'"
log = logging.getLogger("localmap")


def _prefix(text: str) -> str:
    return Keys(text).prefix


# The options (nearly) every command shares, declared here once.
PREFIX = Option("prefix", _prefix, DEFAULT_PREFIX, "key prefix")
LOG_LEVEL = Option("log_level", choice(*LOG_LEVELS), "info", ", ".join(LOG_LEVELS), metavar="LEVEL")


class Stopped(Exception):
    """SIGINT/SIGTERM came before the command had started its work: a clean exit."""


class Failed(RuntimeError):
    """The command could not do its job; the message is the one line the user sees."""


@dataclass(frozen=True, slots=True)
class Command:
    """What a command is: its name and help, its settings, and whether it speaks Zenoh.

    ``section`` names the command's table in the settings file and its role in log lines.
    ``arguments`` adds what is not a setting (positional files, one-off switches).
    """

    prog: str
    description: str
    section: str
    options: Sequence[Option] = ()
    zenoh: bool = True
    zenoh_default: str = DEFAULT_MODE  # what -m's help calls the default
    arguments: Callable[[argparse.ArgumentParser], None] | None = None
    epilog: str | None = None

    @property
    def zenoh_options(self) -> tuple[Option, ...]:
        return zenoh_settings(self.zenoh_default) if self.zenoh else ()

    @property
    def all_options(self) -> tuple[Option, ...]:
        """Every setting of the command, the Zenoh flags included: what :func:`run` resolves."""
        return (*self.options, *self.zenoh_options)

    def parser(self) -> argparse.ArgumentParser:
        p = _OneLineParser(prog=self.prog, description=self.description, epilog=self.epilog)
        if self.arguments is not None:
            self.arguments(p)
        if self.options or self.zenoh:
            add_options(p, self.options)
        if self.zenoh:
            add_options(p, self.zenoh_options, title="Zenoh", settings_file=False)
        return p


# An error line shows at most this much of any one word of what it was given: a 300-digit
# number or a 100 kB argument is named by its start and its length, not repeated.
ECHO_CHARS = 100
_LONG_WORD = re.compile(rf"\S{{{ECHO_CHARS + 1},}}")


def shorten(message: str) -> str:
    """``message`` with each word longer than :data:`ECHO_CHARS` cut to its start and its
    length (``1000000000…(301 characters)``)."""
    return _LONG_WORD.sub(lambda m: f"{m[0][: ECHO_CHARS // 2]}…({len(m[0])} characters)", message)


class _OneLineParser(argparse.ArgumentParser):
    """argparse, with its errors as the one line every other bad input gets."""

    def error(self, message: str) -> NoReturn:
        self.exit(USAGE, f"{self.prog}: error: {shorten(message)}\n")


class Invocation:
    """One run of a command: its resolved settings, its stop event and its Zenoh session.

    The session opens on first use (so a tool can check its files first) and closes when the
    run ends, whatever happened.
    """

    def __init__(
        self,
        command: Command,
        ns: argparse.Namespace,
        settings: Mapping[str, Any],
        stop: threading.Event,
    ) -> None:
        self.command = command
        self.args = ns
        self.settings = settings
        self.stop = stop
        self._zenoh = zenoh_from(settings) if command.zenoh else ZenohOptions()
        self._session: zenoh.Session | None = None

    @property
    def zenoh_options(self) -> ZenohOptions:
        return self._zenoh

    @property
    def keys(self) -> Keys:
        return Keys(str(self.settings.get("prefix", Keys().prefix)))

    @property
    def session(self) -> zenoh.Session:
        """The session, opened on first use; a service waits for its router as long as it
        takes (one line says so), until the run is stopped."""
        return self.open_session(wait=None)

    def open_session(self, wait: float | None) -> zenoh.Session:
        """Open the session, waiting at most ``wait`` s (None: until stopped) for a router."""
        if self._session is not None:
            return self._session
        deadline = None if wait is None else time.monotonic() + wait
        said = False
        while True:
            try:
                self._session = open_session(self._zenoh)
                if said:
                    log.info("connected to the Zenoh router")
                return self._session
            except ZenohConfigError as e:
                raise Failed(str(e)) from None
            except RouterUnreachable as e:
                where = ", ".join(e.endpoints)
                if deadline is not None and time.monotonic() >= deadline:
                    msg = f"no Zenoh router at {where} ({HOW_TO_ROUTER})"
                    raise Failed(msg) from None
                if not said and deadline is None:  # a bounded wait says it once, as it fails
                    said = True
                    log.warning("waiting for a Zenoh router at %s (%s)", where, HOW_TO_ROUTER)
            left = (
                ROUTER_RETRY_S
                if deadline is None
                else min(ROUTER_RETRY_S, deadline - time.monotonic())
            )
            if self.stop.wait(max(0.0, left)):
                raise Stopped

    def close(self) -> None:
        if self._session is not None:
            try:
                self._session.close()
            finally:
                self._session = None


Body = Callable[[Invocation], int | None]


def fail(prog: str, code: int, message: str) -> int:
    """Print the one-line reason and give the exit code back."""
    first = message.strip().splitlines()[0] if message.strip() else "failed"
    sys.stderr.write(f"{prog}: error: {shorten(first)}\n")
    sys.stderr.flush()
    return code


def run(command: Command, argv: Sequence[str] | None, body: Body) -> int:
    parser = command.parser()
    ns = parser.parse_args(argv)  # argparse's own errors exit 2 with one line
    try:
        settings = resolve(ns, command.all_options, section=command.section)
        setup_logging(str(settings.get("log_level", LOG_LEVEL.default)), command.section)
        if command.zenoh:
            zenoh_from(settings).check()
    except (SettingsError, ZenohConfigError, ValueError) as e:
        return fail(command.prog, USAGE, str(e))
    inv = Invocation(command, ns, settings, stop_on_signals())
    try:
        rc = body(inv)
    except Stopped:
        return 0
    except Failed as e:
        return fail(command.prog, FAILURE, str(e))
    except (SettingsError, ZenohConfigError) as e:
        return fail(command.prog, USAGE, str(e))
    finally:
        inv.close()
    return int(rc or 0)
