"""Coverage paused around work in code it does not measure.

Under coverage's C tracer (Python 3.11) every line of Python pays for a callback, in files it
does not record too: the exact oracle's ``Fraction`` arithmetic and mcap_ros2's pure-Python
decoders ran 2-5x slower under ``./dev test``. What runs inside :func:`uncovered` is the tests'
own oracle or another project's code; the product's code it happens to call is covered by the
tests that exercise it.

It takes the tracer off this thread and puts it back (``sys.settrace``: coverage's tracer
re-installs itself at the next call). ``Coverage.stop()``/``start()`` would do it for every
thread, but each start re-checks every imported module, which cost more than it saved."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from functools import wraps
from typing import ParamSpec, TypeVar

P = ParamSpec("P")
R = TypeVar("R")


@contextmanager
def uncovered() -> Iterator[None]:
    """No tracing in this thread while the block runs (nothing changes without a tracer)."""
    tracer = sys.gettrace()
    if tracer is None:
        yield
        return
    sys.settrace(None)
    try:
        yield
    finally:
        sys.settrace(tracer)


def uncovered_call(fn: Callable[P, R]) -> Callable[P, R]:
    """``fn``, always run :func:`uncovered`: for an oracle the tracer only slows down."""

    @wraps(fn)
    def run(*args: P.args, **kwargs: P.kwargs) -> R:
        with uncovered():
            return fn(*args, **kwargs)

    return run


def uncovered_env() -> dict[str, str]:
    """This process's environment less coverage's start-up variables: for a subprocess that
    runs none of the product (a package build), which coverage would only slow down."""
    return {k: v for k, v in os.environ.items() if not k.startswith("COVERAGE_PROCESS_")}
