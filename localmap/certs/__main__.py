"""``localmap certs``: make the robot CA and the per-service certificates of the secured profile.

localmap certs init  [--dir DIR] [--router-host HOST]...   CA + router, scanner, mapper, viewer
localmap certs issue NAME [--dir DIR] [--cn CN] [--host HOST]...   one more leaf
localmap certs show  [--dir DIR]                             what is there, checked against the CA
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from common.cli import Command, Failed, Invocation, run
from common.settings import SettingsError, int_in
from localmap.certs import (
    CA_DAYS,
    LEAF_DAYS,
    ROUTER_HOSTS,
    CertError,
    Pair,
    init_robot,
    inspect,
    issue,
)

PROG = "localmap certs"
DEFAULT_DIR = Path("certs")


_days = int_in(1, 36500, "days")


def _arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def validity(sp: argparse.ArgumentParser, flag: str, default: int, what: str) -> None:
        sp.add_argument(
            flag,
            type=_days,
            default=default,
            metavar="DAYS",
            help=f"{what} (default {default} days)",
        )

    def folder(sp: argparse.ArgumentParser) -> None:
        sp.add_argument(
            "-d",
            "--dir",
            type=Path,
            default=DEFAULT_DIR,
            help=f"certificate folder (default ./{DEFAULT_DIR})",
        )

    init = sub.add_parser(
        "init",
        help="the CA plus router, scanner, mapper and viewer certificates",
        description="Create ca.pem/ca.key and a certificate for each role: router, scanner, "
        "mapper, viewer. The common name is the role, which the router's ACL matches.",
    )
    folder(init)
    init.add_argument(
        "--router-host",
        action="append",
        default=[],
        metavar="HOST",
        help="a name or address the services dial the router by, e.g. pi.local or "
        f"192.168.1.10 (repeatable; {', '.join(ROUTER_HOSTS)} are always included)",
    )
    validity(init, "--days", LEAF_DAYS, "leaf validity")
    validity(init, "--ca-days", CA_DAYS, "CA validity")
    init.add_argument("--force", action="store_true", help="replace existing files")

    iss = sub.add_parser(
        "issue",
        help="one more certificate signed by the CA",
        description="Sign NAME.pem/NAME.key with the CA in the folder, e.g. a second viewer: "
        "'localmap certs issue laptop --cn viewer'.",
    )
    folder(iss)
    iss.add_argument("name", help="file name (NAME.pem, NAME.key)")
    iss.add_argument("--cn", default=None, help="common name, i.e. the ACL role (default NAME)")
    iss.add_argument(
        "--host",
        action="append",
        default=[],
        metavar="HOST",
        help="subject alternative name, needed on a certificate that listens (repeatable)",
    )
    validity(iss, "--days", LEAF_DAYS, "validity")
    iss.add_argument("--force", action="store_true", help="replace existing files")

    show = sub.add_parser("show", help="list the certificates and check them against the CA")
    folder(show)


COMMAND = Command(
    prog=PROG,
    description="Make the robot's certificate authority and one TLS certificate per "
    "service, for the secured Zenoh profile (mutual TLS, access control by common name).",
    section="certs",
    zenoh=False,
    arguments=_arguments,
)


def _made(pairs: Sequence[Pair]) -> None:
    for p in pairs:
        print(f"wrote {p.cert} and {p.key}")


def _certs(inv: Invocation) -> int:
    ns = inv.args
    if ns.dir.exists() and not ns.dir.is_dir():
        raise SettingsError(f"--dir {ns.dir}: is a file; give the certificates' directory")
    try:
        if ns.command == "init":
            _made(
                init_robot(
                    ns.dir,
                    router_hosts=ns.router_host,
                    days=ns.days,
                    ca_days=ns.ca_days,
                    force=ns.force,
                )
            )
            print(
                f"keep {ns.dir / 'ca.key'} off the robot; copy ca.pem and each board's own "
                "pairs to /etc/localmap/certs/ (see docs/deploy.md)"
            )
        elif ns.command == "issue":
            _made(
                [
                    issue(
                        ns.dir,
                        ns.name,
                        common_name=ns.cn,
                        hosts=ns.host,
                        days=ns.days,
                        force=ns.force,
                    )
                ]
            )
        else:
            infos = inspect(ns.dir)
            if not infos:
                msg = f"no certificates in {ns.dir} (make them with '{PROG} init --dir {ns.dir}')"
                raise Failed(msg)
            bad = 0
            for i in infos:
                if i.signed_by_ca is None:
                    check = "no ca.pem to check"
                elif i.signed_by_ca:
                    check = "signed by ca.pem"
                else:
                    check = "NOT signed by ca.pem"
                    bad += 1
                kind = "CA" if i.is_ca else "leaf"
                hosts = ",".join(i.hosts) or "-"
                print(
                    f"{i.path.name:<16} {kind:<4} CN={i.common_name:<18} hosts={hosts} "
                    f"until {i.not_after:%Y-%m-%d}  {check}"
                )
            return 1 if bad else 0
    except CertError as e:
        raise Failed(str(e)) from None
    except OSError as e:
        where = f"{e.filename}: " if e.filename else ""
        raise Failed(f"{where}{e.strerror or e}") from None
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run(COMMAND, argv, _certs)


if __name__ == "__main__":
    sys.exit(main())
