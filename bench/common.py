"""Shared benchmark helpers: medians of repeated timings, machine description, and printing or
writing a section of docs/benchmarks.md."""

from __future__ import annotations

import argparse
import multiprocessing
import os
import platform
import re
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import numpy.typing as npt

from common.messages import Grid
from mapper_service.grid import GridSpec

DOC = Path(__file__).resolve().parents[1] / "docs" / "benchmarks.md"


def median_us(fn: Callable[[], object], *, repeat: int = 2000, warmup: int = 50) -> float:
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter_ns()
        fn()
        samples.append(time.perf_counter_ns() - t0)
    return statistics.median(samples) / 1000.0


def sample_grid(
    data: npt.NDArray[np.int8], spec: GridSpec | None = None, *, seq: int = 1, stamp_ns: int = 1
) -> Grid:
    """A Grid v1 message of ``spec`` (the mapper's default) holding ``data``, as the mapper
    would publish it for scan ``seq``."""
    spec = spec or GridSpec()
    ox, oy = spec.origin
    return Grid(
        seq=seq,
        stamp_ns=stamp_ns,
        frame_id="laser",
        resolution=spec.resolution,
        width=spec.width,
        height=spec.height,
        position=(ox, oy, 0.0),
        data=data,
        values=spec.values,
        scan_seq=seq,
    )


def machine() -> str:
    cpu = platform.processor() or "unknown CPU"
    try:
        text = Path("/proc/cpuinfo").read_text()
        m = re.search(r"model name\s*:\s*(.+)", text)
        if m:
            cpu = m.group(1).strip()
    except OSError:
        pass
    return (
        f"{os.cpu_count()} cores, {cpu}; Python {platform.python_version()}, "
        f"NumPy {np.__version__}, {platform.system()} {platform.machine()}"
    )


def write_section(title: str, body: str) -> None:
    """Replace the ``## title`` section of docs/benchmarks.md with ``body``."""
    text = DOC.read_text()
    head = f"## {title}\n"
    start = text.index(head) + len(head)
    nxt = text.find("\n## ", start)
    end = len(text) if nxt < 0 else nxt + 1
    DOC.write_text(text[:start] + "\n" + body.strip() + "\n\n" + text[end:].lstrip("\n"))


def report(title: str, lines: list[str], *, write: bool) -> None:
    """Print a benchmark's section (Markdown); with ``write``, also put it in
    docs/benchmarks.md under ``## title``."""
    body = "\n".join(lines)
    print(body)
    if write:
        write_section(title, body)


def _spin() -> None:
    while True:
        pass


class Hogs:
    """``count`` busy processes holding the CPUs while the block runs: a busy board."""

    def __init__(self, count: int) -> None:
        self._procs = [multiprocessing.Process(target=_spin, daemon=True) for _ in range(count)]

    def __enter__(self) -> Hogs:
        for p in self._procs:
            p.start()
        return self

    def __exit__(self, *exc: object) -> None:
        for p in self._procs:
            p.terminate()
        for p in self._procs:
            p.join()


def windowed_args(doc: str | None, *, rounds: int, quick: bool = False) -> argparse.Namespace:
    """The flags of a benchmark that measures rows over windows, in turns: ``--seconds`` (a
    window), ``--rounds`` (turns of each row), ``--write``; ``--quick`` where it has one."""
    ap = argparse.ArgumentParser(description=doc)
    ap.add_argument("--seconds", type=float, default=15.0, help="measured window per row")
    ap.add_argument("--rounds", type=int, default=rounds, help="turns of each row")
    if quick:
        ap.add_argument("--quick", action="store_true", help="few kernel runs (a smoke test)")
    ap.add_argument("--write", action="store_true", help="rewrite its docs/benchmarks.md section")
    return ap.parse_args()
