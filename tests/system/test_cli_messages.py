"""What a user sees when a command is used wrongly: every command's help reads cleanly, and
each mistake is one line on stderr naming the flag, file or value, exit 2 for bad input and 1
for a runtime failure, never a traceback.

The help and bad-input checks call the command's own ``main`` in this process, as
``python -m localmap`` does (``sys.exit(main())``), with stdout and stderr captured at their file
descriptors: a process start per check cost the suite ~1.5 s of CPU each. What needs a process
of its own runs as a subprocess: every check that opens a Zenoh session (no router, a busy
port, what listens), and one of each kind (help, a bad flag) through the real entry point.
Loopback only; no router unless the check needs one busy or absent."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import pytest

import mapper_service.__main__
import scanner_service.__main__
from common.router import free_port
from localmap.__main__ import COMMANDS
from localmap.__main__ import main as localmap_main
from tests.support.services import ROOT

BIN = Path(sys.executable).parent
HOW_TO = "start one with 'localmap router', or run 'localmap demo'"
Main = Callable[[Sequence[str]], int]


@dataclass(frozen=True)
class Ran:
    """What a command did: its exit code and what it wrote."""

    returncode: int
    stdout: str
    stderr: str


def _clean_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("LOCALMAP_", "ZENOH_"))}
    return {**env, "PYTHONPATH": str(ROOT)}


def _spawn(args: Sequence[str], cwd: Path, timeout: float = 20.0) -> Ran:
    """``python -m localmap ARGS`` in its own process."""
    p = subprocess.run(
        [sys.executable, "-m", "localmap", *args],
        check=False,
        cwd=cwd,
        env=_clean_env(),
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    return Ran(p.returncode, p.stdout, p.stderr)


@pytest.fixture
def run(
    monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str], tmp_path: Path
) -> Iterator[Callable[..., Ran]]:
    """``run(args, main=localmap's)``: the command's ``main`` in this process, in ``tmp_path``,
    with no LOCALMAP_/ZENOH_ variables; its exit code as the interpreter would give it."""
    for key in list(os.environ):
        if key.startswith(("LOCALMAP_", "ZENOH_")):
            monkeypatch.delenv(key)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", ["localmap"])
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

    def call(args: Sequence[str], main: Main = localmap_main) -> Ran:
        capfd.readouterr()
        try:
            code = main(list(args))
        except SystemExit as e:  # argparse's --help and its errors
            code = e.code if isinstance(e.code, int) else int(e.code is not None)
        out, err = capfd.readouterr()
        return Ran(code, out, err)

    yield call
    for s, h in handlers.items():  # a command sets its own stop-on-signal handlers
        signal.signal(s, h)


def _one_line(p: Ran, rc: int, *needles: str) -> str:
    """The command exited ``rc`` with exactly one line on stderr holding every needle."""
    err = p.stderr.strip()
    assert p.returncode == rc, (p.returncode, p.stderr)
    assert "Traceback" not in p.stderr
    assert len(err.splitlines()) == 1, err
    for n in needles:
        assert n in err, (n, err)
    return err


# --- help -------------------------------------------------------------------------------------

HELPS = [pytest.param([c, "--help"]) for c in COMMANDS]
HELPS += [pytest.param(["certs", sub, "--help"]) for sub in ("init", "issue", "show")]
MARKUP = re.compile(r"``|:(class|func|meth|data|attr):|default: (None|False|\)|$)", re.M)


@pytest.mark.parametrize("args", HELPS, ids=" ".join)
def test_help_reads_cleanly(args: list[str], run: Callable[..., Ran]) -> None:
    p = run(args)
    assert p.returncode == 0, p.stderr
    text = " ".join(p.stdout.split())
    assert not MARKUP.search(p.stdout), MARKUP.search(p.stdout)
    # A setting whose help already says what applies does not also claim "default: none".
    for m in re.finditer(
        r"\(default[^()]*(\([^()]*\))?[^()]*\)[^()]*\(env [A-Z_]+; default: none\)", text
    ):
        pytest.fail(f"two defaults: {m.group(0)}")
    assert "--log-level LOG_LEVEL" not in text  # the metavar is LEVEL


@pytest.mark.parametrize("cmd", ["view", "snapshot", "status", "record", "foxglove"])
def test_the_mode_help_says_what_e_alone_does(cmd: str, run: Callable[..., Ran]) -> None:
    text = " ".join(run([cmd, "--help"]).stdout.split())
    assert "default: peer, connecting to the router at tcp/127.0.0.1:7447 unless -e or -l)" in text


def test_the_router_help_names_its_own_default(run: Callable[..., Ran]) -> None:
    text = " ".join(run(["router", "--help"]).stdout.split())
    assert "default: router, listening on tcp/127.0.0.1:7447)" in text


@pytest.mark.parametrize("args", [["--help"], ["mapper", "--help"]], ids=["localmap", "mapper"])
def test_the_entry_point_prints_what_main_does(
    args: list[str], run: Callable[..., Ran], tmp_path: Path
) -> None:
    """The real ``python -m localmap`` writes the same help, and exits the same, as the
    in-process calls the other checks make."""
    own = _spawn(args, tmp_path)
    here = run(args)
    assert own.returncode == here.returncode == 0, own.stderr
    assert own.stdout == here.stdout
    assert "usage: " in own.stdout


# --- settings files -----------------------------------------------------------------------------


SETTINGS_MISTAKES = [
    # (file text, the words the line must hold)
    ("prefix = true\n", ["prefix", "expected a string or a number, not true"]),
    ("[viewer]\nhttp_port = false\n", ["http_port", "not false"]),
    ("[viewer]\nhttp_prot = 8000\n", ["[viewer] has no setting 'http_prot'", "http_port"]),
    ("[viewer]\nallow_host = ['a', 'b']\n", ["allow_host", "expected one value"]),
    ("[viewer]\nhttp_port = 8765.5\n", ["http_port", "is not a TCP port (0..65535"]),
    ("viewer = 3\n", ["viewer must be a table"]),
    ("x = = 1\n", ["settings file", "line 1"]),
]


@pytest.mark.parametrize(
    ("text", "needles"), SETTINGS_MISTAKES, ids=[t for t, _ in SETTINGS_MISTAKES]
)
def test_a_wrong_settings_file_is_one_line_exit_2(
    text: str, needles: list[str], run: Callable[..., Ran], tmp_path: Path
) -> None:
    (tmp_path / "s.toml").write_text(text)
    p = run(["view", "--settings", "s.toml"])
    _one_line(p, 2, "localmap view: error:", "s.toml", *needles)


def test_a_key_of_another_section_is_no_mistake(tmp_path: Path) -> None:
    """Top-level keys and other services' tables are shared: only the command's own table is
    checked for names it does not know."""
    (tmp_path / "s.toml").write_text(
        'unrelated = 1\n[scanner]\nport = "/dev/x"\n[mapper.scanners.a]\nx = 1\n'
    )
    port = free_port()
    p = _spawn(
        [
            "snapshot",
            "--settings",
            "s.toml",
            "-m",
            "client",
            "-e",
            f"tcp/127.0.0.1:{port}",
            "--timeout",
            "0.5",
        ],
        tmp_path,
    )
    _one_line(p, 1, "no Zenoh router")  # it got past the file


@pytest.mark.parametrize(
    ("args", "needles"),
    [
        (["--settings", "missing.toml"], ["settings file missing.toml", "No such file"]),
        (["--settings", "adir"], ["settings file adir", "Is a directory"]),
        (["-c", "missing.json5"], ["Zenoh config missing.json5", "No such file"]),
        (["-c", "adir"], ["Zenoh config adir", "Is a directory"]),
    ],
    ids=["settings-missing", "settings-directory", "config-missing", "config-directory"],
)
@pytest.mark.parametrize("cmd", ["view", "snapshot", "status"])
def test_a_missing_or_directory_file_is_one_line_exit_2(
    cmd: str, args: list[str], needles: list[str], run: Callable[..., Ran], tmp_path: Path
) -> None:
    (tmp_path / "adir").mkdir()
    _one_line(run([cmd, *args]), 2, f"localmap {cmd}: error:", *needles)


# --- Zenoh flags --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("args", "needles"),
    [
        (["--cfg", 'mode:"bogus"'], ['mode="bogus"', "unknown variant `bogus`, expected one of"]),
        (["--cfg", "nokv"], ["--cfg 'nokv': expected KEY:VALUE"]),
        (["-e", "127.0.0.1:7447"], ["--connect '127.0.0.1:7447'", "tcp/127.0.0.1:7447"]),
        (["--cfg", "foo/bar:1"], ["Zenoh config foo/bar=1: unknown key"]),
        (["-c", "syntax.json5"], ["Zenoh config syntax.json5:", "(line 1, column 9)"]),
        (["-c", "value.json5"], ["Zenoh config value.json5: unknown variant `clint`", "line 1"]),
    ],
    ids=["cfg-value", "cfg-shape", "endpoint", "cfg-key", "file-syntax", "file-value"],
)
def test_a_bad_zenoh_flag_is_one_plain_line_exit_2(
    args: list[str], needles: list[str], run: Callable[..., Ran], tmp_path: Path
) -> None:
    (tmp_path / "syntax.json5").write_text('{ mode: "client", \n bogus')
    (tmp_path / "value.json5").write_text('{ mode: "clint" }')
    err = _one_line(run(["status", *args]), 2, *needles)
    for debris in ("Json5Err", "Message {", "Location", 'Str("', "-->", ".rs:"):
        assert debris not in err, err


# --- no router, a busy port -----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("cmd", "wait"),
    [("snapshot", ["--timeout", "0.5"]), ("status", ["--wait", "0.5"])],
    ids=["snapshot", "status"],
)
def test_no_router_is_one_line_naming_it_and_how_to_start_one(
    cmd: str, wait: list[str], tmp_path: Path
) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    t0 = time.monotonic()
    p = _spawn([cmd, "-m", "client", "-e", endpoint, *wait], tmp_path)
    assert time.monotonic() - t0 < 10  # a one-shot tool gives up; it does not wait for ever
    err = _one_line(p, 1, f"no Zenoh router at {endpoint} ({HOW_TO})")
    assert "Unable to connect" not in err


@pytest.fixture
def busy_port() -> Iterator[int]:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        yield int(s.getsockname()[1])


def test_a_router_on_a_busy_port_is_one_plain_line_exit_1(busy_port: int, tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{busy_port}"
    err = _one_line(_spawn(["router", "-l", endpoint], tmp_path), 1, f"{endpoint} is in use")
    assert ".rs:" not in err and "cargo" not in err


def test_a_viewer_on_a_busy_port_is_one_line_exit_1(busy_port: int, tmp_path: Path) -> None:
    p = _spawn(["view", "-m", "peer", "--http-port", str(busy_port)], tmp_path)
    _one_line(p, 1, f"cannot serve on 127.0.0.1:{busy_port}", "--http-port 0")


# --- output and input paths ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("out", "needles"),
    [
        ("adir", ["--out adir: is a directory"]),
        ("nodir/map.png", ["--out nodir/map.png: no directory nodir"]),
    ],
    ids=["directory", "no-parent"],
)
def test_a_snapshot_that_could_not_be_written_is_bad_input_at_once(
    out: str, needles: list[str], run: Callable[..., Ran], tmp_path: Path
) -> None:
    """Said before waiting for any grid: no router is needed to find this mistake."""
    (tmp_path / "adir").mkdir()
    port = free_port()
    p = run(["snapshot", "--out", out, "-m", "client", "-e", f"tcp/127.0.0.1:{port}"])
    _one_line(p, 2, "localmap snapshot: error:", *needles)


@pytest.mark.parametrize("sub", ["init", "show"])
def test_certs_given_a_file_for_its_folder_is_one_line_exit_2(
    sub: str, run: Callable[..., Ran], tmp_path: Path
) -> None:
    (tmp_path / "f").write_text("x")
    _one_line(run(["certs", sub, "--dir", "f"]), 2, "--dir f: is a file")


def test_certs_show_on_an_empty_folder_says_how_to_make_them(
    run: Callable[..., Ran], tmp_path: Path
) -> None:
    (tmp_path / "empty").mkdir()
    p = run(["certs", "show", "--dir", "empty"])
    _one_line(p, 1, "localmap certs: error: no certificates in empty", "certs init --dir empty")


# --- nothing listens beyond loopback unless asked -----------------------------------------------


def _listening(pid: int) -> list[str]:
    out = subprocess.run(["ss", "-Hltnp"], capture_output=True, text=True, check=True).stdout
    return [line.split()[3] for line in out.splitlines() if f"pid={pid}," in line]


@pytest.mark.skipif(
    not any((Path(d) / "ss").exists() for d in os.environ.get("PATH", "").split(":")),
    reason="no ss",
)
def test_e_without_m_is_a_peer_listening_on_loopback_only(tmp_path: Path) -> None:
    """``-e`` alone leaves Zenoh's default mode, peer, which listens on every interface unless
    told: with no -l and no file it listens on 127.0.0.1 only."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "localmap", "view", "-e", endpoint, "--http-port", "0"],
        cwd=tmp_path,
        env=_clean_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 15
        addrs: list[str] = []
        while time.monotonic() < deadline and len(addrs) < 2:  # the Zenoh listener and the page
            time.sleep(0.2)
            addrs = _listening(proc.pid)
        assert len(addrs) >= 2, addrs
        assert all(a.startswith("127.0.0.1:") for a in addrs), addrs
    finally:
        proc.terminate()
        proc.wait(10)


MAINS: dict[str, Main] = {
    "scanner": scanner_service.__main__.main,
    "mapper": mapper_service.__main__.main,
    "localmap": localmap_main,
}


@pytest.mark.parametrize(
    ("service", "argv"),
    [
        ("scanner", ["--port", "x", "--baudrate", "-5"]),
        ("mapper", ["--stale-timeout", "inf"]),
        ("mapper", ["--stale-timeout", "nan"]),
        ("mapper", ["--resolution", "0"]),
        ("localmap", ["view", "--http-port", "70000"]),
    ],
)
def test_numeric_flags_are_range_checked(
    service: str, argv: list[str], run: Callable[..., Ran]
) -> None:
    _one_line(run(argv, MAINS[service]), 2, "error:")


def test_a_service_process_given_a_bad_flag_exits_2_with_one_line() -> None:
    p = subprocess.run(
        [sys.executable, "-m", "mapper_service", "--resolution", "0"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert p.returncode == 2, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert p.stderr.startswith("localmap-mapper: error:") and "--resolution" in p.stderr, p.stderr
