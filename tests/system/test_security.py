"""The secured profile on loopback: mutual TLS with certificates from ``localmap certs``, and
the access control of config/secure/router.json5 at a Python router, which loads that file as
shipped (only the listen address and the certificate paths are changed for the test).

Who may connect: a certificate from the robot CA, and nothing else (plain TCP, no client
certificate, a certificate from another CA). What they may do: each role only its own keys;
a forbidden put vanishes at the router. And the real services run under that ACL.
"""

from __future__ import annotations

import json
import os
import stat
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import zenoh
import zenoh.ext

from common.grid_age import decode_grid_age
from common.keys import Keys
from common.messages import decode_grid, decode_status
from common.ros2.cdr import decode_tf_message
from common.ros2.messages import LASER_SCAN, OCCUPANCY_GRID, TF_MESSAGE
from common.zenoh_setup import ZenohOptions, zenoh_config
from localmap.__main__ import main as localmap_main
from localmap.certs import CertError, inspect, issue, make_ca
from localmap.certs import init_robot as make_robot_pki
from scanner_service.emulator import DeviceConfig, Emulator
from tests.conftest import ROOT, Service, free_port
from tests.support.samples import Samples, decoded, raw
from tests.support.sync import late_sample, matched_publisher, wait_matching

SECURE = ROOT / "config" / "secure"
KEYS = Keys()  # the ACL is written for the default prefix
REFUSAL_TIMEOUT_MS = 1500  # how long a refused client keeps trying before zenoh.open fails


@dataclass(frozen=True)
class Pki:
    robot: Path  # ca + router, scanner, mapper, viewer (localmap certs init)
    other: Path  # another CA, with a "scanner" certificate of its own


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Pki:
    robot = tmp_path_factory.mktemp("robot-certs")
    assert localmap_main(["certs", "init", "--dir", str(robot)]) == 0
    other = tmp_path_factory.mktemp("other-certs")
    make_ca(other, common_name="somebody else's CA")
    issue(other, "scanner")
    return Pki(robot, other)


def _tls(certs: Path, name: str) -> tuple[str, ...]:
    """``--cfg`` values pointing the shipped file's certificate paths into ``certs``."""
    return (
        f"transport/link/tls/root_ca_certificate:{json.dumps(str(certs / 'ca.pem'))}",
        f"transport/link/tls/connect_certificate:{json.dumps(str(certs / f'{name}.pem'))}",
        f"transport/link/tls/connect_private_key:{json.dumps(str(certs / f'{name}.key'))}",
    )


class SecureRouter:
    def __init__(self, certs: Path) -> None:
        self.endpoint = f"tls/127.0.0.1:{free_port()}"
        conf = zenoh.Config.from_file(str(SECURE / "router.json5"))
        conf.insert_json5("listen/endpoints", json.dumps([self.endpoint]))
        for key, file in (
            ("root_ca_certificate", "ca.pem"),
            ("listen_certificate", "router.pem"),
            ("listen_private_key", "router.key"),
        ):
            conf.insert_json5(f"transport/link/tls/{key}", json.dumps(str(certs / file)))
        self.session = zenoh.open(conf)

    def client_conf(
        self, role: str, certs: Path, name: str | None = None, *extra: str
    ) -> zenoh.Config:
        """The shipped secure file of ``role``, dialling this router, with ``name``'s pair."""
        opts = ZenohOptions(
            config=str(SECURE / f"{role}.json5"),
            connect=(self.endpoint,),
            cfg=(*_tls(certs, name or role), *extra),
        )
        return zenoh_config(opts)

    def client(self, role: str, certs: Path, name: str | None = None) -> zenoh.Session:
        return zenoh.open(self.client_conf(role, certs, name))

    def service_args(self, role: str, certs: Path) -> list[str]:
        args = ["-c", str(SECURE / f"{role}.json5"), "-e", self.endpoint]
        for kv in _tls(certs, role):
            args += ["--cfg", kv]
        return args


@pytest.fixture
def router(pki: Pki) -> Iterator[SecureRouter]:
    r = SecureRouter(pki.robot)
    try:
        yield r
    finally:
        r.session.close()


@pytest.fixture
def sessions() -> Iterator[list[zenoh.Session]]:
    opened: list[zenoh.Session] = []
    yield opened
    for s in opened:
        s.close()


# --- who may connect ---------------------------------------------------------------------------


def test_a_robot_certificate_connects_and_is_known_by_its_cn(
    pki: Pki, router: SecureRouter, sessions: list[zenoh.Session]
) -> None:
    viewer = router.client("viewer", pki.robot)
    sessions.append(viewer)
    assert [str(z) for z in viewer.info.routers_zid()] == [str(router.session.info.zid())]
    # The router identifies the session by its certificate's common name: the ACL's subject.
    names = {link.auth_identifier for link in router.session.info.links()}
    assert "viewer" in names, names


@pytest.mark.parametrize("how", ["plain-tcp", "no-certificate", "other-ca", "untrusted-router"])
def test_everything_else_is_refused(pki: Pki, router: SecureRouter, how: str) -> None:
    quick = (f"connect/timeout_ms:{REFUSAL_TIMEOUT_MS}",)
    if how == "plain-tcp":  # the plain set-up's client file, dialling the TLS port over TCP
        opts = ZenohOptions(
            config=str(ROOT / "config" / "client" / "viewer.json5"),
            connect=(router.endpoint.replace("tls/", "tcp/"),),
            cfg=quick,
        )
        conf = zenoh_config(opts)
    elif how == "no-certificate":  # trusts the router, shows nothing of its own
        conf = zenoh.Config()
        for key, value in (
            ("mode", "client"),
            ("connect/endpoints", [router.endpoint]),
            ("connect/timeout_ms", REFUSAL_TIMEOUT_MS),
            ("scouting/multicast/enabled", False),
            ("transport/link/tls/root_ca_certificate", str(pki.robot / "ca.pem")),
        ):
            conf.insert_json5(key, json.dumps(value))
    elif how == "other-ca":  # a "scanner" certificate, but not from the robot CA
        conf = router.client_conf("scanner", pki.other, None, *quick)
        conf.insert_json5(
            "transport/link/tls/root_ca_certificate", json.dumps(str(pki.robot / "ca.pem"))
        )
    else:  # a good client certificate, but the client trusts another CA than the router's
        conf = router.client_conf("viewer", pki.robot, None, *quick)
        conf.insert_json5(
            "transport/link/tls/root_ca_certificate", json.dumps(str(pki.other / "ca.pem"))
        )
    with pytest.raises(zenoh.ZError):
        zenoh.open(conf).close()
    # And the router never admitted it.
    assert not router.session.info.links()


# --- what they may do --------------------------------------------------------------------------


FORGERIES = [
    # (who, a key it may not put, a key it may put)
    ("scanner", KEYS.grid, KEYS.scan),  # the scanner may not publish grids
    ("scanner", KEYS.status("mapper"), KEYS.status("scanner")),  # nor speak for the mapper
    ("mapper", KEYS.scan, KEYS.grid),  # the mapper may not publish scans
    ("mapper", KEYS.status("scanner"), "local_map"),
    ("scanner", KEYS.odom, KEYS.scan),  # odometry is the base's alone: no scanner ...
    ("mapper", KEYS.odom, KEYS.grid),  # ... nor mapper may move the robot's pose
]


@pytest.mark.parametrize("case", FORGERIES, ids=lambda c: f"{c[0]}-puts-{c[1]}")
def test_a_forbidden_put_is_dropped_at_the_router(
    pki: Pki, router: SecureRouter, sessions: list[zenoh.Session], case: tuple[str, str, str]
) -> None:
    who, forged_key, allowed_key = case
    viewer = router.client("viewer", pki.robot)
    sender = router.client(who, pki.robot)
    sessions += [viewer, sender]
    inboxes = {k: Samples(viewer, k, raw) for k in ("localmap/**", "local_map", "scan")}
    forged = sender.declare_publisher(forged_key)
    allowed = sender.declare_publisher(allowed_key)
    # Both publishers know the viewer subscribes: the forged put does leave the sender and
    # reaches the router, which is where it has to stop.
    wait_matching(forged)
    wait_matching(allowed)
    forged.put(b"forged")
    allowed.put(b"marker")
    # The marker went through the same router after the forged put, on the same link: had
    # the forged one been forwarded, it would be here first.
    inboxes[allowed_key if allowed_key in inboxes else "localmap/**"].wait(b"marker".__eq__)
    everything = [(a.key, a.value) for box in inboxes.values() for a in box.arrivals()]
    assert (forged_key, b"forged") not in everything, everything


def test_a_viewers_certificate_cannot_put_odometry(
    pki: Pki, router: SecureRouter, sessions: list[zenoh.Session]
) -> None:
    """The mapper subscribes to odometry on every key form; a viewer's odometry is dropped at
    the router (the viewer is not even told of the subscriber), the base's gets through, and
    the base may put nothing else."""
    mapper = router.client("mapper", pki.robot)
    viewer = router.client("viewer", pki.robot)
    base = router.client("base", pki.robot)
    sessions += [mapper, viewer, base]
    keys = (KEYS.odom, "odom", "0/odom/nav_msgs::msg::dds_::Odometry_/RIHS01_x")
    inboxes = [Samples(mapper, k, raw) for k in keys]
    grids = Samples(mapper, KEYS.grid, raw)
    for key, box in zip(keys, inboxes, strict=True):
        viewer.declare_publisher(key).put(b"forged")
        # a query after it on the viewer's link: once answered, the router has handled the put
        viewer.get(KEYS.grid, timeout=5.0)
        matched_publisher(base, key).put(b"marker")
        box.wait(b"marker".__eq__)
    assert all(b"forged" not in box.values() for box in inboxes), [b.values() for b in inboxes]
    # The base's put on a grid key is dropped too: its marker on odometry comes after it.
    base.declare_publisher(KEYS.grid).put(b"forged grid")
    base.declare_publisher(KEYS.odom).put(b"marker 2")
    inboxes[0].wait(b"marker 2".__eq__)
    assert grids.values() == []


def test_only_the_mapper_may_answer_grid_queries(
    pki: Pki, router: SecureRouter, sessions: list[zenoh.Session]
) -> None:
    mapper = router.client("mapper", pki.robot)
    scanner = router.client("scanner", pki.robot)
    viewer = router.client("viewer", pki.robot)
    sessions += [mapper, scanner, viewer]
    asked: list[str] = []

    def answer(who: str) -> Any:
        def on_query(q: zenoh.Query) -> None:
            asked.append(f"{who} by {q.parameters}")
            q.reply(KEYS.grid, who.encode())

        return on_query

    inbox = Samples(viewer, "localmap/**", raw)
    # The scanner's queryable first. A put from the same session, once it reached the viewer,
    # shows the router has handled the declaration before it (one link, in order). The put
    # waits for the viewer's subscriber to match: that declaration comes on the viewer's own
    # link, in no order with the scanner's, and a put the router handles before it is lost.
    queryables = [scanner.declare_queryable(KEYS.grid, answer("scanner"))]
    matched_publisher(scanner, KEYS.scan).put(b"scanner declared")
    inbox.wait(b"scanner declared".__eq__)
    queryables.append(mapper.declare_queryable(KEYS.grid, answer("mapper")))
    matched_publisher(mapper, KEYS.grid).put(b"mapper declared")
    inbox.wait(b"mapper declared".__eq__)

    replies = [r.ok.payload for r in viewer.get(f"{KEYS.grid}?by=viewer", timeout=5) if r.ok]
    assert [p.to_bytes() for p in replies] == [b"mapper"]
    assert asked == ["mapper by by=viewer"]
    # A viewer may ask, but may not serve: its queryable is never asked by anyone else. (Its
    # own get after the declaration shows the router has handled that.)
    queryables.append(viewer.declare_queryable(KEYS.grid, answer("viewer")))
    viewer.get(KEYS.grid, timeout=5.0)
    other = router.client("viewer", pki.robot)
    sessions.append(other)
    replies = [r.ok.payload for r in other.get(f"{KEYS.grid}?by=other", timeout=5) if r.ok]
    assert [p.to_bytes() for p in replies] == [b"mapper"]
    assert [a for a in asked if a.endswith("by=other")] == ["mapper by by=other"]
    for q in queryables:
        q.undeclare()


def test_the_services_run_under_the_acl(
    pki: Pki, router: SecureRouter, spawn: type[Service], tmp_path: Path
) -> None:
    """The real scanner and mapper, each with its own certificate and the shipped secure file:
    everything they need gets through (scans, grids, the ROS 2 copies, status, liveliness,
    the grid queryable), so the ACL is not merely strict but sufficient."""
    link = tmp_path / "hokuyo"
    emulator = Emulator(DeviceConfig(), link=link).start()
    viewer = router.client("viewer", pki.robot)
    try:
        keys = [KEYS.grid, KEYS.scan, "local_map", "scan", KEYS.status("mapper")]
        inboxes = {k: Samples(viewer, k, raw) for k in keys}
        scanner = spawn(
            [
                "-m",
                "scanner_service",
                "--port",
                str(link),
                *router.service_args("scanner", pki.robot),
            ]
        )
        mapper = spawn(["-m", "mapper_service", *router.service_args("mapper", pki.robot)])
        scanner.wait_for(r"scanner ready")
        mapper.wait_for(r"mapper ready")

        def arrived(key: str, pred: Any) -> bytes:
            return inboxes[key].wait(pred)

        arrived(KEYS.grid, lambda p: not decode_grid(p).stale)
        arrived(KEYS.scan, lambda p: len(p) > 100)
        arrived("scan", lambda p: p[:4] == b"\x00\x01\x00\x00")  # CDR little-endian
        arrived("local_map", lambda p: p[:4] == b"\x00\x01\x00\x00")
        # The mapper sees the scanner's liveliness token through the router.
        arrived(KEYS.status("mapper"), lambda p: decode_status(p).fields["scanner_alive"] is True)
        tokens = {
            str(r.ok.key_expr) for r in viewer.liveliness().get(KEYS.alive_all, timeout=3) if r.ok
        }
        assert tokens == {KEYS.alive("scanner"), KEYS.alive("mapper")}
        replies = [r.ok for r in viewer.get(KEYS.grid, timeout=3) if r.ok]
        assert len(replies) == 1 and decode_grid(replies[0].payload.to_bytes()).width > 0
        # The ROS 2 map's late-joiner cache answers too (its @adv keys are allowed).
        adv = [r.ok for r in viewer.liveliness().get("local_map/@adv/**", timeout=3) if r.ok]
        assert adv, "the local_map publisher's cache token did not get through"
    finally:
        viewer.close()
        emulator.stop()


def test_a_moving_robot_under_the_acl_deskews_remembers_and_costs(
    pki: Pki, router: SecureRouter, spawn: type[Service], tmp_path: Path
) -> None:
    """The robot base's odometry (the emulator's, with the base's certificate), the scanner and
    the mapper with memory and a costmap, each with its own certificate: the grids are placed
    by the odometry (deskewed), the age layer and the costmap reach a viewer."""
    link = tmp_path / "hokuyo"
    viewer = router.client("viewer", pki.robot)
    try:
        grids = Samples(viewer, KEYS.grid, decoded(decode_grid))
        ages = Samples(viewer, KEYS.grid_age, decoded(decode_grid_age))
        costmaps = Samples(viewer, KEYS.costmap, decoded(decode_grid))
        mapper = ["--memory", "3", "--inflation-radius", "0.3", "--status-every", "1"]
        spawn(["-m", "mapper_service", *mapper, *router.service_args("mapper", pki.robot)])
        robot = ["--link", str(link), "--drive", "spin", "--odom", "--no-noise"]
        emulator = ["-m", "scanner_service.emulator", *robot]
        spawn([*emulator, *router.service_args("base", pki.robot)]).wait_for("emulator ready")
        scanner = ["-m", "scanner_service", "--port", str(link)]
        spawn([*scanner, *router.service_args("scanner", pki.robot)]).wait_for("scanner ready")
        placed = grids.wait(lambda g: g.odom is not None and not g.stale, timeout=30)
        assert placed.odom is not None and placed.odom.frame_id
        age = ages.wait(lambda a: bool((a.age > 0).any()), timeout=20)  # cells remembered
        assert (age.width, age.height) == (placed.width, placed.height)
        assert costmaps.wait(lambda c: c.width == placed.width, timeout=20)
    finally:
        viewer.close()


def test_named_scanners_and_the_static_transform_pass_the_acl(
    pki: Pki, router: SecureRouter, spawn: type[Service], tmp_path: Path
) -> None:
    """Two named scanners (each with the scanner's certificate) fused by the mapper, and the
    mapper's latched /tf_static: the grid holds both sources, and a viewer gets the transform
    from the cache of a publisher that started before it."""
    emulators = {n: Emulator(DeviceConfig(), link=tmp_path / n).start() for n in ("front", "rear")}
    viewer = router.client("viewer", pki.robot)
    try:
        grids = Samples(viewer, KEYS.grid, decoded(decode_grid))
        for name, e in emulators.items():
            args = ["--port", str(e.link), "--name", name]
            spawn(["-m", "scanner_service", *args, *router.service_args("scanner", pki.robot)])
        fuse = ["--scanner", "front=0.2,0,0", "--scanner", "rear=-0.2,0,3.14159"]
        mapper = spawn(["-m", "mapper_service", *fuse, *router.service_args("mapper", pki.robot)])
        mapper.wait_for(r"mapper ready")
        both = {"front": "fresh", "rear": "fresh"}
        grids.wait(lambda g: g.sources == both, timeout=20)  # both named scanners got through
        tf = late_sample(viewer, "tf_static")  # the latched transform got through the ACL
        assert decode_tf_message(tf.payload.to_bytes()).transforms
    finally:
        viewer.close()
        for e in emulators.values():
            e.stop()


def test_the_services_rmw_zenoh_output_passes_the_acl(
    pki: Pki, router: SecureRouter, spawn: type[Service], tmp_path: Path
) -> None:
    """``--ros2 rmw-zenoh`` under the ACL: a ROS 2 node's session (certificate CN ``ros2``)
    sees both nodes and their publishers in the graph, gets scans and maps with rmw_zenoh's
    attachment, and a late TRANSIENT_LOCAL reader gets the map and the transform from the
    caches (their @adv keys, heartbeat included, are allowed)."""
    from tests.support.services import MOUNT_ARGS

    from .test_rmw_zenoh import (
        LATCHED_OFFERED,
        SCAN_OFFERED,
        Graph,
        attached,
        check_attachments,
        check_node,
        data_key,
        late_sample,
        node_present,
        raw_data,
    )

    if not (pki.robot / "ros2.pem").exists():
        issue(pki.robot, "ros2")
    link = tmp_path / "hokuyo"
    emulator = Emulator(DeviceConfig(), link=link).start()
    ros2 = zenoh.open(router.client_conf("viewer", pki.robot, "ros2"))  # the viewer's file
    try:
        graph = Graph(ros2)
        scans = Samples(ros2, data_key(0, "/scan", LASER_SCAN), raw_data)
        grids = Samples(ros2, data_key(0, "/local_map", OCCUPANCY_GRID), raw_data)
        rmw = ["--ros2", "rmw-zenoh"]
        scanner = spawn(
            ["-m", "scanner_service", "--port", str(link), *rmw,
             *router.service_args("scanner", pki.robot)]
        )  # fmt: skip
        mapper = spawn(
            ["-m", "mapper_service", *rmw, *MOUNT_ARGS, *router.service_args("mapper", pki.robot)]
        )
        scanner.wait_for(r"scanner ready")
        mapper.wait_for(r"mapper ready")
        graph.wait(node_present("localmap_scanner", 1), "the scanner's node and publisher")
        graph.wait(node_present("localmap_mapper", 2), "the mapper's node and publishers")
        zids = {e.zid for e in graph.entities.values()}
        check_node(graph, zids, "localmap_scanner", "/", {"/scan": (LASER_SCAN, SCAN_OFFERED)})
        check_node(
            graph, zids, "localmap_mapper", "/",
            {"/local_map": (OCCUPANCY_GRID, LATCHED_OFFERED),
             "/tf_static": (TF_MESSAGE, LATCHED_OFFERED)},
        )  # fmt: skip
        scans.wait_count(5)
        grids.wait_count(5)
        check_attachments(attached(scans))
        check_attachments(attached(grids))
        assert scans.values()[0][0][:4] == b"\x00\x01\x00\x00"  # CDR little-endian
        for topic, type_name in (("/local_map", OCCUPANCY_GRID), ("/tf_static", TF_MESSAGE)):
            late = late_sample(ros2, data_key(0, topic, type_name))
            assert (
                late.attachment is not None and late.payload.to_bytes()[:4] == b"\x00\x01\x00\x00"
            )
        scanner.stop()
        mapper.stop()
        graph.wait(lambda es: not es, "the tokens gone with the services")
        for h in (scans, grids, graph):
            h.close()
    finally:
        ros2.close()
        emulator.stop()


# --- localmap certs ---------------------------------------------------------------------------


def test_certs_init_makes_a_ca_and_one_pair_per_role(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = tmp_path / "certs"
    assert localmap_main(["certs", "init", "--dir", str(d), "--router-host", "board-a.local",
                          "--router-host", "192.168.1.10"]) == 0  # fmt: skip
    for name in ("ca", "router", "scanner", "mapper", "viewer", "base"):
        assert stat.S_IMODE(os.stat(d / f"{name}.key").st_mode) == 0o600
        assert (d / f"{name}.pem").exists()
    infos = {i.path.stem: i for i in inspect(d)}
    assert infos["ca"].is_ca and not infos["scanner"].is_ca
    assert {i.common_name for n, i in infos.items() if n != "ca"} == {
        "router",
        "scanner",
        "mapper",
        "viewer",
        "base",
    }
    assert {"board-a.local", "192.168.1.10", "127.0.0.1", "localhost", "router"} <= set(
        infos["router"].hosts
    )
    assert all(i.signed_by_ca for i in infos.values())
    capsys.readouterr()
    assert localmap_main(["certs", "show", "--dir", str(d)]) == 0
    assert "NOT" not in capsys.readouterr().out


def test_certs_refuse_to_overwrite_and_flag_strangers(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = tmp_path / "certs"
    make_robot_pki(d)
    before = (d / "ca.key").read_bytes()
    assert localmap_main(["certs", "init", "--dir", str(d)]) == 1
    assert (d / "ca.key").read_bytes() == before
    err = capsys.readouterr().err
    assert "exists" in err and err.count("\n") == 1  # one line
    # A second viewer: another file, the same role for the ACL.
    assert localmap_main(["certs", "issue", "laptop", "--cn", "viewer", "--dir", str(d)]) == 0
    assert {i.path.stem: i.common_name for i in inspect(d)}["laptop"] == "viewer"
    with pytest.raises(CertError):
        issue(d, "../escape")
    # A certificate from elsewhere is called out.
    other = tmp_path / "other"
    make_ca(other)
    issue(other, "stranger")
    (d / "stranger.pem").write_bytes((other / "stranger.pem").read_bytes())
    capsys.readouterr()
    assert localmap_main(["certs", "show", "--dir", str(d)]) == 1
    assert "stranger.pem" in capsys.readouterr().out
    assert {i.path.stem: i.signed_by_ca for i in inspect(d)}["stranger"] is False


def test_the_acl_is_default_deny_by_common_name() -> None:
    acl = zenoh.Config.from_file(str(SECURE / "router.json5")).get_json("access_control")
    acl = json.loads(acl)
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    rules = {r["id"] for r in acl["rules"]}
    subjects = {s["id"]: s for s in acl["subjects"]}
    for p in acl["policies"]:
        assert set(p["rules"]) <= rules and set(p["subjects"]) <= set(subjects)
    # Subjects only by certificate common name (zids are not authenticated).
    for s in subjects.values():
        assert {k for k, v in s.items() if v is not None} == {"id", "cert_common_names"}, s
    # The scanner may put only its own keys.
    by_id = {r["id"]: r for r in acl["rules"]}
    scanner = next(p for p in acl["policies"] if p["subjects"] == ["scanner"])
    puts = {
        k
        for rid in scanner["rules"]
        if "put" in by_id[rid]["messages"] and "ingress" in by_id[rid]["flows"]
        for k in by_id[rid]["key_exprs"]
    }
    assert puts == {
        KEYS.scan,
        "scan",
        KEYS.status("scanner"),
        f"{KEYS.scan}/*",  # a named scanner's (--name NAME) keys
        "scan/*",
        KEYS.status("scanner") + ".$*",
        "0/scan/sensor_msgs::msg::dds_::LaserScan_/*",  # the rmw_zenoh copy
    }


def test_the_certs_folder_is_private_whatever_the_umask(tmp_path: Path) -> None:
    d = tmp_path / "certs"
    old = os.umask(0)
    try:
        assert localmap_main(["certs", "init", "--dir", str(d)]) == 0
    finally:
        os.umask(old)
    assert stat.S_IMODE(d.stat().st_mode) == 0o700
    assert stat.S_IMODE((d / "ca.key").stat().st_mode) == 0o600
