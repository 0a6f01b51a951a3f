"""Zenoh key expressions, declared once for every service and tool."""

from __future__ import annotations

import re
from dataclasses import dataclass

DEFAULT_PREFIX = "localmap"
ROLES = ("scanner", "mapper", "viewer")
_PREFIX = re.compile(r"[A-Za-z0-9_\-.]+(/[A-Za-z0-9_\-.]+)*")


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

    @property
    def grid(self) -> str:
        return f"{self.prefix}/grid"

    def status(self, role: str) -> str:
        return f"{self.prefix}/status/{role}"

    @property
    def status_all(self) -> str:
        return f"{self.prefix}/status/*"

    def alive(self, role: str) -> str:
        return f"{self.prefix}/alive/{role}"

    @property
    def alive_all(self) -> str:
        return f"{self.prefix}/alive/*"
