"""The deployment kit, checked as files: every Zenoh config parses with zenoh itself and says
what its set-up needs; compose.yaml validates with Docker Compose; the systemd units pass
``systemd-analyze verify``; the udev rule and the image hold what the units and compose rely
on. Tools that are not installed skip their test (CI installs them)."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from common.zenoh_setup import ZenohOptions, zenoh_config
from localmap.__main__ import COMMANDS
from tests.conftest import ROOT

CONFIG = ROOT / "config"
SYSTEMD = ROOT / "deploy" / "systemd"
UDEV_RULE = ROOT / "deploy" / "udev" / "99-hokuyo.rules"
ROLES = ("scanner", "mapper", "viewer")
EXEC = "/opt/localmap/venv/bin/localmap"


def _rel(p: Path) -> str:
    return str(p.relative_to(ROOT))


def _get(conf: zenoh.Config, key: str) -> Any:
    return json.loads(conf.get_json(key))


ALL_CONFIGS = sorted(CONFIG.rglob("*.json5"))


# --- Zenoh configs ---------------------------------------------------------------------------


def test_each_set_up_has_a_file_per_role() -> None:
    names = {_rel(p) for p in ALL_CONFIGS}
    expected = {"config/router.json5", "config/ros2-bridge.json5", "config/secure/router.json5"}
    expected |= {f"config/{d}/{r}.json5" for d in ("client", "peer", "secure") for r in ROLES}
    expected |= {"config/secure/ros2-bridge.json5", "config/secure/base.json5"}
    assert names == expected


@pytest.mark.parametrize("path", ALL_CONFIGS, ids=_rel)
def test_every_zenoh_config_parses(path: Path) -> None:
    conf = zenoh.Config.from_file(str(path))
    mode = _get(conf, "mode")
    folder = path.parent.name
    if path.stem == "router":
        assert mode == "router"
        assert _get(conf, "listen/endpoints"), "a router must listen"
    elif folder == "peer":
        assert mode == "peer"
    else:
        assert mode == "client"
    assert path.read_text().lstrip().startswith("//"), "every file says what it is for"


CLIENTS = [p for p in ALL_CONFIGS if _get(zenoh.Config.from_file(str(p)), "mode") == "client"]


@pytest.mark.parametrize("path", CLIENTS, ids=_rel)
def test_clients_wait_for_and_return_to_the_router(path: Path) -> None:
    conf = zenoh.Config.from_file(str(path))
    (endpoint,) = _get(conf, "connect/endpoints")
    assert endpoint.endswith(":7447")
    assert _get(conf, "scouting/multicast/enabled") is False
    retry = _get(conf, "connect/retry")
    assert retry is not None and retry["period_max_ms"] <= 1000, "reconnect within a second"
    if path.stem != "ros2-bridge":  # the bridge reads no timeout of ours
        timeout = _get(conf, "connect/timeout_ms")
        assert 0 < timeout <= 30000, "wait for the router at start-up, then fail loudly"


@pytest.mark.parametrize("role", ROLES)
def test_peers_find_each_other_by_multicast(role: str) -> None:
    conf = zenoh.Config.from_file(str(CONFIG / "peer" / f"{role}.json5"))
    assert _get(conf, "scouting/multicast/enabled") is True
    assert "peer" in _get(conf, "scouting/multicast/autoconnect")["peer"]
    (listen,) = _get(conf, "listen/endpoints")
    # A fixed port for the two services (firewalls); any port for a viewer sharing a board.
    assert listen == ("tcp/[::]:0" if role == "viewer" else "tcp/[::]:7447")


@pytest.mark.parametrize("path", sorted((CONFIG / "secure").glob("*.json5")), ids=_rel)
def test_the_secured_profile_is_mutual_tls_only(path: Path) -> None:
    conf = zenoh.Config.from_file(str(path))
    tls = _get(conf, "transport/link/tls")
    assert tls["enable_mtls"] is True
    assert tls["root_ca_certificate"] == "/etc/localmap/certs/ca.pem"
    if path.stem == "router":
        endpoints = _get(conf, "listen/endpoints")
        assert tls["listen_certificate"] == "/etc/localmap/certs/router.pem"
        assert tls["listen_private_key"] == "/etc/localmap/certs/router.key"
    else:
        endpoints = _get(conf, "connect/endpoints")
        # Each role's own pair: its common name is what the router's ACL knows it by.
        assert tls["connect_certificate"] == f"/etc/localmap/certs/{path.stem}.pem"
        assert tls["connect_private_key"] == f"/etc/localmap/certs/{path.stem}.key"
    assert endpoints and all(e.startswith("tls/") for e in endpoints)


def test_flags_override_the_file_and_zenoh_config_names_it() -> None:
    mapper = str(CONFIG / "client" / "mapper.json5")
    env = {"ZENOH_CONFIG": mapper}
    conf = zenoh_config(ZenohOptions(connect=("tcp/127.0.0.1:9",)), env=env)
    assert _get(conf, "connect/endpoints") == ["tcp/127.0.0.1:9"]  # the flag wins ...
    assert _get(conf, "connect/timeout_ms") == 10000  # ... over a file read from ZENOH_CONFIG
    scanner = str(CONFIG / "client" / "scanner.json5")
    conf = zenoh_config(ZenohOptions(config=scanner), env=env)
    assert _get(conf, "transport/link/tx/lease") == 2000  # -c wins over ZENOH_CONFIG
    conf = zenoh_config(ZenohOptions(config=scanner, cfg=("transport/link/tx/lease:5000",)))
    assert _get(conf, "transport/link/tx/lease") == 5000


# --- compose ---------------------------------------------------------------------------------


def _compose() -> list[str] | None:
    docker = shutil.which("docker")
    if docker:
        probe = subprocess.run(
            [docker, "compose", "version"], capture_output=True, text=True, check=False
        )
        if probe.returncode == 0:
            return [docker, "compose"]
    legacy = shutil.which("docker-compose")
    return [legacy] if legacy else None


@pytest.fixture(scope="module")
def compose() -> Iterator[Any]:
    cmd = _compose()
    if cmd is None:
        pytest.skip("neither 'docker compose' nor docker-compose is installed")
    # Only compose.yaml's own defaults: no variables from the caller's environment.
    env = {k: v for k, v in os.environ.items() if not k.startswith(("LOCALMAP_", "ZENOH_"))}

    def run(*args: str) -> str:
        p = subprocess.run(
            [*cmd, "-f", str(ROOT / "compose.yaml"), *args],
            capture_output=True,
            text=True,
            cwd=ROOT,
            env=env,
            timeout=60,
            check=False,
        )
        assert p.returncode == 0, f"{' '.join(args)}: {p.stderr}"
        return p.stdout

    yield run


def test_compose_validates_and_names_the_services(compose: Any) -> None:
    core = {"router", "scanner", "mapper", "viewer"}
    # (docker-compose 1.x lists services of every profile here, Compose v2 only the default)
    assert core <= set(compose("config", "--services").split()) <= core | {"ros2-bridge"}
    assert set(compose("--profile", "ros2", "config", "--services").split()) == core | {
        "ros2-bridge"
    }
    text = compose("--profile", "ros2", "config")
    assert re.search(r"profiles:\s*\n\s*- ros2\b", text), "the bridge is an optional profile"


@pytest.mark.parametrize("profile", ["plain", "secure"])
def test_compose_refers_to_files_that_exist(compose: Any, profile: str) -> None:
    args = ["--profile", "ros2"]
    if profile == "secure":
        args = ["--env-file", str(CONFIG / "secure" / "compose.env"), *args]
    text = compose(*args, "config")
    used = set(re.findall(r"/etc/localmap/zenoh/([\w./-]+\.json5)", text))
    assert len(used) == 5, used  # the router, three services and the bridge
    for rel in used:
        assert (CONFIG / rel).is_file(), f"compose refers to config/{rel}"
    assert all(("secure/" in u) == (profile == "secure") for u in used), used
    scheme = "tls" if profile == "secure" else "tcp"
    assert re.findall(r"\b(tcp|tls)/router:7447", text) == [scheme] * 3
    # The certificate folder (short volume syntax from docker-compose 1.x, long from v2).
    certs = set(re.findall(r"(\S+):/etc/localmap/certs:ro", text))
    certs |= set(re.findall(r"source: (\S+)\s+target: /etc/localmap/certs\b", text))
    (source,) = certs
    if profile == "plain":
        assert source.endswith("/deploy/no-certs") and Path(source).is_dir()
    else:  # made by `localmap certs init --dir certs`
        assert source == str(ROOT / "certs")
    # Our image runs localmap commands that exist.
    for command in re.findall(r"command:\s*\n\s*-\s*(\w+)", text):
        assert command in COMMANDS or command == "-c", command


# --- systemd and udev ------------------------------------------------------------------------


def _unit(path: Path) -> dict[str, list[str]]:
    """``Key=value`` lines (all sections; keys may repeat)."""
    out: dict[str, list[str]] = {}
    for line in path.read_text().splitlines():
        if "=" in line and not line.lstrip().startswith(("#", ";")):
            key, _, value = line.partition("=")
            out.setdefault(key.strip(), []).append(value.strip())
    return out


UNITS = sorted(SYSTEMD.glob("*.service"))


def _verify_errors(unit: Path) -> list[str]:
    tool = shutil.which("systemd-analyze")
    if tool is None:
        pytest.skip("systemd-analyze is not installed")
    p = subprocess.run(
        [tool, "verify", "--man=no", str(unit)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
        cwd=unit.parent,
    )
    # It exits 0 on warnings, so its error output is what counts. The one expected complaint
    # is that the venv of a real install is not on this machine.
    missing = f"Command {EXEC} is not executable"
    return [line for line in p.stderr.splitlines() if line.strip() and missing not in line]


def test_the_units_are_one_per_service() -> None:
    expected = sorted(f"localmap-{r}.service" for r in (*ROLES, "router"))
    assert [u.name for u in UNITS] == expected


@pytest.mark.parametrize("unit", UNITS, ids=lambda u: u.name)
def test_units_pass_systemd_analyze_verify(unit: Path) -> None:
    assert _verify_errors(unit) == []


def test_the_lint_does_catch_a_broken_unit(tmp_path: Path) -> None:
    broken = tmp_path / "localmap-scanner.service"
    text = (SYSTEMD / broken.name).read_text()
    broken.write_text(text.replace("Restart=on-failure", "Restart=sometimes"))
    errors = _verify_errors(broken)
    assert any("sometimes" in e for e in errors), errors


@pytest.mark.parametrize("unit", UNITS, ids=lambda u: u.name)
def test_units_run_unprivileged_and_restart_on_failure(unit: Path) -> None:
    u = _unit(unit)
    role = unit.stem.removeprefix("localmap-")
    assert u["User"] == ["localmap"] and u["Group"] == ["localmap"]
    assert u["Restart"] == ["on-failure"]
    assert u["NoNewPrivileges"] == ["yes"] and u["ProtectSystem"] == ["strict"]
    (exec_start,) = u["ExecStart"]
    command = "view" if role == "viewer" else role
    assert exec_start.split()[:2] == [EXEC, command] and command in COMMANDS
    zenoh_file = f"/etc/localmap/zenoh/{role}.json5"
    if role == "router":
        assert exec_start.endswith(f" -c {zenoh_file}")
    else:
        assert f"ZENOH_CONFIG={zenoh_file}" in u["Environment"]


def test_the_scanner_unit_follows_the_device() -> None:
    u = _unit(SYSTEMD / "localmap-scanner.service")
    assert u["BindsTo"] == ["dev-hokuyo.device"]
    assert "dev-hokuyo.device" in " ".join(u["After"]).split()
    assert u["WantedBy"] == ["dev-hokuyo.device"]
    assert u["SupplementaryGroups"] == ["dialout"]
    assert "--port /dev/hokuyo" in u["ExecStart"][0]


def _udev_tokens() -> list[tuple[str, str, str]]:
    lines = [ln for ln in UDEV_RULE.read_text().splitlines() if ln and not ln.startswith("#")]
    assert len(lines) == 1, lines
    token = re.compile(r'\s*([A-Z_]+(?:\{[^}]+\})?)\s*(==|!=|\+=|:=|=)\s*"([^"]*)"\s*(?:,|$)')
    out, pos = [], 0
    while pos < len(lines[0]):
        m = token.match(lines[0], pos)
        assert m, f"udev rule syntax at {lines[0][pos:]!r}"
        out.append((m[1], m[2], m[3]))
        pos = m.end()
    return out


def test_the_udev_rule_names_the_hokuyo_for_dialout_and_systemd() -> None:
    tokens = _udev_tokens()
    for t in [
        ("SUBSYSTEM", "==", "tty"),
        ("ATTRS{idVendor}", "==", "15d1"),
        ("GROUP", "=", "dialout"),
        ("MODE", "=", "0660"),
        ("SYMLINK", "+=", "hokuyo"),
        ("TAG", "+=", "systemd"),
    ]:
        assert t in tokens, t
    # The device unit systemd derives from the symlink is the one the scanner unit binds to.
    escape = shutil.which("systemd-escape")
    if escape:
        name = subprocess.run(
            [escape, "--path", "--suffix=device", "/dev/hokuyo"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        assert name == _unit(SYSTEMD / "localmap-scanner.service")["BindsTo"][0]


# --- the image -------------------------------------------------------------------------------


def test_the_image_holds_every_package_and_runs_unprivileged() -> None:
    dockerfile = (ROOT / "Dockerfile").read_text()
    copied = {
        src.rstrip("/")
        for line in dockerfile.splitlines()
        if line.startswith("COPY ")
        for src in line.split()[1:-1]
    }
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    packages = {p.rstrip("*") for p in project["tool"]["setuptools"]["packages"]["find"]["include"]}
    assert packages | {"pyproject.toml", "setup.py", project["project"]["readme"]} <= copied
    assert re.search(r"^USER localmap$", dockerfile, re.M)
    assert re.search(r'^ENTRYPOINT \["localmap"\]$', dockerfile, re.M)
    ignore = (ROOT / ".dockerignore").read_text().splitlines()
    assert "*" in ignore  # nothing but what is let back in
    assert all(f"!{c}" in ignore or f"!{c}/" in ignore for c in copied), copied
    assert "**/*.key" in ignore, "keys must never be baked into the image"
