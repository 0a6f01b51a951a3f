"""docs/architecture.md draws the mapper's stages from the code: the list it shows, and the
module of each, are the core's."""

from __future__ import annotations

import re
from pathlib import Path

from mapper_service.core import STAGES

ROOT = Path(__file__).resolve().parents[2]
DOC = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")


def test_the_documented_stage_list_is_the_cores() -> None:
    (line,) = re.findall(r"^stages: (.+)$", DOC, flags=re.MULTILINE)
    assert tuple(s.strip() for s in line.split("→")) == STAGES


def test_each_stage_has_a_row_naming_a_module_that_exists() -> None:
    rows = re.findall(r"^\| (\w+) \| `(mapper_service/[\w/]+\.py)` \|", DOC, flags=re.MULTILINE)
    assert tuple(stage for stage, _ in rows) == STAGES
    for _, module in rows:
        assert (ROOT / module).is_file(), module
