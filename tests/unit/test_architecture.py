"""docs/architecture.md draws the mapper's stages from the code: the list it shows, and the
module of each, are the core's."""

from __future__ import annotations

import ast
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


def _imports(path: Path) -> set[str]:
    """The top-level packages a module imports (anywhere in it, deferred imports too)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            out.add(node.module.split(".")[0])
    return out


MAPPER = sorted((ROOT / "mapper_service").rglob("*.py"))


def test_no_mapper_module_that_opens_zenoh_imports_numpy() -> None:
    io = [p for p in MAPPER if "zenoh" in _imports(p)]
    assert ROOT / "mapper_service" / "service.py" in io
    assert [p.name for p in io if "numpy" in _imports(p)] == []


# The core and every stage it runs: no Zenoh, no threads of their own, no clock (the table
# builder's executor is given to the core, and locks guard what other threads read).
SANS_IO = (
    *("core", "admission", "filters", "motion", "odometry", "fusion", "deskew", "layers"),
    *("memory", "footprint", "costmap"),  # the layers' own modules
)


def test_the_core_and_its_stages_do_no_io_and_read_no_clock() -> None:
    for name in SANS_IO:
        path = ROOT / "mapper_service" / f"{name}.py"
        assert not _imports(path) & {"zenoh", "time", "socket"}, name
        text = path.read_text(encoding="utf-8")
        assert "threading.Thread" not in text and "ThreadPoolExecutor(" not in text, name


# Class names declared twice across the packages: only the ROS 2 message mirrors in
# common/ros2/messages.py, named as ROS 2 names its types (nav_msgs/Odometry,
# geometry_msgs/Pose) and always used qualified (``ros.Odometry``) beside our own Odometry v1
# and Pose. CONTRIBUTING: no two classes share a name otherwise.
KNOWN_TWICE = {"Odometry", "Pose"}


def test_no_new_class_name_is_declared_twice_across_the_packages() -> None:
    where: dict[str, list[str]] = {}
    for package in ("common", "scanner_service", "mapper_service", "localmap"):
        for path in sorted((ROOT / package).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if isinstance(node, ast.ClassDef):
                    where.setdefault(node.name, []).append(str(path.relative_to(ROOT)))
    twice = {name: paths for name, paths in where.items() if len(paths) > 1}
    assert set(twice) <= KNOWN_TWICE, twice
