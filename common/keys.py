"""Zenoh key expressions, declared once for every service and tool.

Several scanners on one robot each take a name (``scanner --name front``). A named scanner
publishes on ``<prefix>/scan/<name>`` and reports as the *member* ``scanner.<name>``: status on
``<prefix>/status/scanner.<name>``, liveliness on ``<prefix>/alive/scanner.<name>``. A member
is one key chunk, so ``<prefix>/status/*`` and ``<prefix>/alive/*`` still see every service,
and the part before the first ``.`` is the role (:func:`role_of`). An unnamed scanner keeps
``<prefix>/scan`` and the member ``scanner``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

DEFAULT_PREFIX = "localmap"
# Named scanners one consumer (viewer, recorder, Foxglove bridge) follows at most: a robot has
# one to four; a flood of invented names must not make it open channels without end.
MAX_SCANNERS = 8
ROLES = ("scanner", "mapper", "viewer")
_PREFIX = re.compile(r"[A-Za-z0-9_\-.]+(/[A-Za-z0-9_\-.]+)*")
_NAME = re.compile(r"[A-Za-z0-9_\-]{1,64}")


def scanner_name(text: str) -> str:
    """A scanner's name as a key chunk allows it: 1-64 letters, digits, '_' or '-'."""
    if not _NAME.fullmatch(text):
        msg = f"scanner name {text!r}: use 1-64 letters, digits, '_' or '-'"
        raise ValueError(msg)
    return text


def member(role: str, name: str = "") -> str:
    """The last key chunk a service reports under: ``role``, or ``role.name`` when named."""
    return f"{role}.{scanner_name(name)}" if name else role


def role_of(member_or_key: str) -> str:
    """The role of a member (``scanner.front`` → ``scanner``), or of a status/alive key."""
    return member_or_key.rsplit("/", 1)[-1].split(".", 1)[0]


@dataclass(frozen=True, slots=True)
class Keys:
    """All keys under one prefix (``localmap`` unless a robot runs several stacks)."""

    prefix: str = DEFAULT_PREFIX

    def __post_init__(self) -> None:
        if not _PREFIX.fullmatch(self.prefix):
            msg = f"prefix {self.prefix!r}: use path chunks of letters, digits, '_', '-', '.'"
            raise ValueError(msg)

    @property
    def scan(self) -> str:
        return f"{self.prefix}/scan"

    def scan_of(self, name: str = "") -> str:
        """The scan key of scanner ``name``: ``<prefix>/scan/<name>``; unnamed, ``scan``."""
        return f"{self.scan}/{scanner_name(name)}" if name else self.scan

    @property
    def scan_all(self) -> str:
        """Every named scanner's scans: ``<prefix>/scan/*`` (not the unnamed ``scan``)."""
        return f"{self.scan}/*"

    def scanner_of(self, key: str) -> str:
        """The scanner name a scan key belongs to: ``""`` for ``<prefix>/scan``, ``front``
        for ``<prefix>/scan/front``; ValueError for any other key."""
        if key == self.scan:
            return ""
        head, _, name = key.rpartition("/")
        if head != self.scan:
            msg = f"{key!r} is not a scan key under {self.prefix!r}"
            raise ValueError(msg)
        return scanner_name(name)

    @property
    def grid(self) -> str:
        return f"{self.prefix}/grid"

    @property
    def grid_age(self) -> str:
        """The grid's age layer (the mapper's ``--memory``): which cells are remembered."""
        return f"{self.prefix}/grid/age"

    @property
    def odom(self) -> str:
        """The robot's odometry (Odometry v1), which the mapper reads."""
        return f"{self.prefix}/odom"

    @property
    def costmap(self) -> str:
        """The mapper's costmap (a Grid v1 of nav2 costs), with ``--inflation-radius``."""
        return f"{self.prefix}/costmap"

    def stream_of(self, key: str) -> str:
        """A key's name in a loss ledger (common.ledger): the key less the prefix (``scan``,
        ``scan/front``, ``grid/age``); a key under no prefix of ours, as it is."""
        head = f"{self.prefix}/"
        return key[len(head) :] if key.startswith(head) else key

    def status(self, role: str) -> str:
        """``role`` is a role or a member (``scanner.front``)."""
        return f"{self.prefix}/status/{role}"

    @property
    def status_all(self) -> str:
        return f"{self.prefix}/status/*"

    def alive(self, role: str) -> str:
        return f"{self.prefix}/alive/{role}"

    @property
    def alive_all(self) -> str:
        return f"{self.prefix}/alive/*"
