"""Traversal tables built in a child process, off the mapper's interpreter.

A table build (~0.1 s for a UG01 on the default grid) on a thread of the mapper's own process
shares the GIL with the scans traced meanwhile, and slows them. :class:`ChildTables` builds it in
a short-lived child instead (``python -m mapper_service.table_worker``): the builder thread
sends the inputs down a pipe, and waits (the GIL released) for the table's arrays to come back,
pickled with out-of-band buffers read straight into place. The child lives only for its build,
at a lower priority than the mapper: about 30 MB (the interpreter and NumPy) plus the build's
peak (~3x the table), in a process of its own, not in the mapper's. The first is started with
the mapper (:meth:`ChildTables.start`), so it has loaded by the first scan and the first table
comes ~0.1 s later; it waits, idle, until then.

Where a child cannot be started, or dies, or sends what cannot be read, the table is built in
the mapper's process as before (pausing between stages while a scan is mapped), the failure is
counted and logged once, and every later table is built that way too. :meth:`ChildTables.close`
kills a child still building; a child whose parent dies is killed by the kernel (Linux's parent
death signal), so no child outlives the mapper.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import pickle
import signal
import struct
import subprocess
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import IO, Any, TypeVar

from mapper_service.deskew import FanTable, build_fan
from mapper_service.grid.spec import F64, GridSpec, Ints
from mapper_service.grid.tables import BeamTable, build_table

_T = TypeVar("_T")

log = logging.getLogger("mapper_service")

_SIZE = struct.Struct("<Q")
_MOST = 1 << 31  # bytes in one piece of a reply, at most (a table is far smaller): else garbage
_PIECES = 64  # buffers in a reply, at most (a table has about 20)
_PR_SET_PDEATHSIG = 1
_NICE = 10  # the child's lower priority: on a busy board, the scans traced meanwhile go first
SPARE_S = 60.0  # how long the child started ahead waits for the first build
# How long a spare let go by its timer has to exit by itself (nothing waits on that thread): at
# a lower priority on a busy board it may still be loading NumPy when told to go (a full test
# run beside a busy loop took it past a second once).
SPARE_EXIT_S = 10.0


class NoTable(Exception):
    """The child ended without a table (its exit status, or what it sent, says why)."""


class ChildTables:
    """A :data:`~mapper_service.grid.tables.TableMaker` that builds each table in a child
    process, or in this one once a child has failed (see the module's docstring).

    Called on the builder's thread, one build at a time; ``pause`` is the in-process build's
    (see :func:`~mapper_service.grid.tables.build_table`). ``command`` starts the child (tests
    give one that cannot start, or dies); ``on_spawn`` is called with each child once started.
    """

    def __init__(
        self,
        *,
        pause: Callable[[], None] | None = None,
        command: Sequence[str] | None = None,
        on_spawn: Callable[[subprocess.Popen[bytes]], None] | None = None,
        spare_s: float = SPARE_S,
    ) -> None:
        self._pause = pause
        self._spare_s = spare_s
        self._timer: threading.Timer | None = None
        self._command = list(command) if command is not None else None
        self._on_spawn = on_spawn
        self._lock = threading.Lock()  # guards _child and _closed (close() comes from another)
        self._child: subprocess.Popen[bytes] | None = None
        self._spare: subprocess.Popen[bytes] | None = None  # started ahead, waiting for work
        self._closed = False
        self.in_child = 0  # tables built by a child
        self.in_process = 0  # tables built here (after a child failed)
        self.failed = 0  # children that could not start, died, or sent no table
        self.failure = ""

    def __call__(
        self, beams: Ints, phi: F64, depth: float, reach: float, spec: GridSpec
    ) -> BeamTable:
        table = self._build(BeamTable, "table", (beams, phi, depth, reach, spec))
        if table is not None:
            return table
        return build_table(beams, phi, depth, reach, spec, pause=self._pause)

    def fan(self, spec: GridSpec, depth: float) -> FanTable:
        """A :data:`~mapper_service.deskew.FanMaker`: the correction's fan table, built the
        same way (in a child, or here once a child has failed)."""
        fan = self._build(FanTable, "fan", (spec, depth))
        return fan if fan is not None else build_fan(spec, depth)

    def _build(self, kind: type[_T], name: str, args: tuple[Any, ...]) -> _T | None:
        """What a child built for ``(name, args)``; None: build it here (counted as such)."""
        if not self.failed:
            try:
                made = self._in_child((name, args))
            except (OSError, EOFError, NoTable, pickle.UnpicklingError, ValueError) as e:
                if self._closed:  # stopping: no table, and no build here either
                    raise
                self._failed(e)
            else:
                if isinstance(made, kind):
                    self.in_child += 1
                    return made
                self._failed(NoTable(f"the child process sent a {type(made).__name__}"))
        self.in_process += 1
        return None

    def start(self) -> None:
        """Start a child ahead of the first build (at the mapper's start, before any scan), so
        the first table does not wait for an interpreter and NumPy to load: the scans traced
        meanwhile are then one or two, not four. It waits, idle, until a build comes, or for
        ``spare_s`` at most (a mapper whose scanner is not there yet does not hold its ~30 MB:
        the first build then starts a child of its own)."""
        try:
            spare = self._spawn()
        except (OSError, NoTable) as e:
            self._failed(e)
            return
        with self._lock:
            self._spare = spare
            self._timer = threading.Timer(self._spare_s, self._drop_spare, (spare,))
            self._timer.daemon = True
            self._timer.start()

    def _drop_spare(self, spare: subprocess.Popen[bytes]) -> None:
        """(The timer's thread) end the child started ahead if no build has taken it."""
        with self._lock:
            if self._spare is not spare:
                return
            self._spare = None
        _end(spare, SPARE_EXIT_S)

    def _failed(self, e: BaseException) -> None:
        self.failed += 1
        self.failure = f"{type(e).__name__}: {e}"
        log.warning(
            "could not build a traversal table in a child process (%s): tables are "
            "built in the mapper's own process from now on",
            self.failure,
        )

    def _start(self) -> subprocess.Popen[bytes]:
        with self._lock:
            spare, self._spare = self._spare, None
        if spare is not None and spare.poll() is None:
            with self._lock:
                self._child = spare
            return spare
        child = self._spawn()
        with self._lock:
            self._child = child
        return child

    def _spawn(self) -> subprocess.Popen[bytes]:
        command = self._command or [
            sys.executable,
            "-m",
            "mapper_service.table_worker",
            str(os.getpid()),
        ]
        # the child imports this very code, installed or not
        root = str(Path(__file__).resolve().parents[1])
        path = os.environ.get("PYTHONPATH")
        env = os.environ | {"PYTHONPATH": root if not path else f"{root}{os.pathsep}{path}"}
        with self._lock:
            if self._closed:
                raise NoTable("stopping")
            return subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)

    def _in_child(self, request: tuple[str, tuple[Any, ...]]) -> object:
        child = self._start()
        try:
            if self._on_spawn is not None:
                self._on_spawn(child)
            stdin, stdout = child.stdin, child.stdout
            assert stdin is not None and stdout is not None  # (both piped)
            with contextlib.suppress(BrokenPipeError):  # (then its exit status says why)
                pickle.dump(request, stdin, protocol=pickle.HIGHEST_PROTOCOL)
                stdin.close()
            table = _receive(stdout)
            if child.wait() != 0:
                raise NoTable(f"the table's child process exited with {child.returncode}")
        except BaseException:
            child.kill()
            child.wait()
            raise
        finally:
            with self._lock:
                self._child = None
            for pipe in (child.stdin, child.stdout):
                if pipe is not None:
                    with contextlib.suppress(OSError):
                        pipe.close()
        return table

    @property
    def building(self) -> bool:
        """Whether a child is building a table now."""
        with self._lock:
            return self._child is not None

    def close(self) -> None:
        """Stop: let the child started ahead go (it exits by itself), kill one still building
        (its build then fails), and start no other."""
        with self._lock:
            self._closed = True
            child, spare = self._child, self._spare
            self._spare = None
            if self._timer is not None:
                self._timer.cancel()
        if spare is not None:
            _end(spare)
        if child is not None:
            with contextlib.suppress(OSError):
                child.kill()
                child.wait()


def _end(idle: subprocess.Popen[bytes], within: float = 1.0) -> None:
    """End a child that waits for its request: its stdin closed, it exits by itself (so it
    ends as any process does, its files written); killed if it does not ``within`` seconds."""
    with contextlib.suppress(OSError):
        if idle.stdin is not None:
            idle.stdin.close()
        try:
            idle.wait(within)
        except subprocess.TimeoutExpired:
            idle.kill()
            idle.wait()
    if idle.stdout is not None:
        with contextlib.suppress(OSError):
            idle.stdout.close()


def _read_exactly(stream: IO[bytes], n: int) -> bytearray:
    """n bytes from ``stream`` into a fresh buffer (the read itself releases the GIL)."""
    buf = bytearray(n)
    view = memoryview(buf)
    got = 0
    while got < n:
        k = stream.readinto(view[got:])  # type: ignore[attr-defined]
        if not k:
            raise EOFError(f"the table's child process sent {got} of {n} bytes")
        got += k
    return buf


def _receive(stream: IO[bytes]) -> object:
    """What :func:`_send` wrote: a pickle whose arrays come as separate buffers."""
    (head_size,) = _SIZE.unpack(_read_exactly(stream, _SIZE.size))
    (count,) = _SIZE.unpack(_read_exactly(stream, _SIZE.size))
    if head_size > _MOST or count > _PIECES:
        raise NoTable("the table's child process sent something else than a table")
    sizes = struct.unpack(f"<{count}Q", _read_exactly(stream, 8 * count)) if count else ()
    if any(size > _MOST for size in sizes):
        raise NoTable("the table's child process sent something else than a table")
    head = _read_exactly(stream, head_size)
    buffers = [_read_exactly(stream, size) for size in sizes]  # writable: a table's scratch
    return pickle.loads(head, buffers=buffers)


def _send(stream: IO[bytes], obj: object) -> None:
    buffers: list[pickle.PickleBuffer] = []
    head = pickle.dumps(obj, protocol=5, buffer_callback=buffers.append)
    raws = [b.raw() for b in buffers]
    stream.write(_SIZE.pack(len(head)) + _SIZE.pack(len(raws)))
    stream.write(struct.pack(f"<{len(raws)}Q", *(r.nbytes for r in raws)))
    stream.write(head)
    for r in raws:
        stream.write(r)
    stream.flush()


def _die_with(parent: int | None) -> None:
    """Be killed when the parent dies (Linux; elsewhere the closed pipe ends the child); None:
    no longer."""
    with contextlib.suppress(OSError, AttributeError):
        sig = signal.SIGKILL if parent is not None else 0
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, sig)
    if parent is not None and os.getppid() != parent:  # it died before the signal was asked for
        raise SystemExit(1)


def main(argv: Sequence[str] | None = None) -> int:
    """The child: one request on stdin, one table on stdout, then exit."""
    args = sys.argv[1:] if argv is None else list(argv)
    if args:
        _die_with(int(args[0]))
    with contextlib.suppress(OSError):  # the mapping thread's traced scans come first
        os.nice(_NICE)
    try:
        name, request = pickle.load(sys.stdin.buffer)
    except EOFError:  # let go before any request (the mapper stopped, or no build came):
        _die_with(None)  # exit by itself, even if the mapper is gone meanwhile (files written)
        return 0
    made: object = build_fan(*request) if name == "fan" else build_table(*request)
    _send(sys.stdout.buffer, made)
    return 0


if __name__ == "__main__":
    sys.exit(main())
