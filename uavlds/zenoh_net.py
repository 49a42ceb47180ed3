"""Zenoh sessions of the fleet: one config builder and one security rule for every process.

flightlink, ``sim-bridge world`` and ``sim-bridge vehicles`` open their sessions through
:func:`session_config`, with the same options (:func:`add_security_arguments`), so a fleet is
secured the same way everywhere:

* **transport authentication**: user-password (``user`` + ``password_file``; the listening
  side also a ``password_dictionary_file`` of ``user:password`` lines), or **mutual** TLS
  (``tls_root_ca`` + ``tls_certificate`` + ``tls_private_key``, all three: every node proves
  itself with a certificate of the fleet's CA, listening and connecting; a publisher holding
  only the public CA certificate is refused);
* **payload signing**: with a fleet key (``fleet_key``, a key file) every VehicleState and
  WorldSnapshot is sealed with HMAC-SHA256 (:func:`uavlds.wire.seal`) and unsigned ones are
  refused.

:func:`check_exposure` is the rule: a session that listens or connects beyond loopback (or
scouts by multicast) needs both, unless ``insecure`` is set explicitly.
Zenoh is imported only when a session is configured.
"""

from __future__ import annotations

import argparse
import ipaddress
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from uavlds.keyfile import KeyFileError, read_key_file


class ZenohSetupError(Exception):
    """A Zenoh session cannot be set up as configured (one line for the user)."""

    user_error = True


def session_config(
    *,
    mode: str = "peer",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    multicast_scouting: bool = False,
    user: str | None = None,
    password_file: str | None = None,
    password_dictionary_file: str | None = None,
    tls_root_ca: str | None = None,
    tls_certificate: str | None = None,
    tls_private_key: str | None = None,
    options: Mapping[str, Any] | None = None,
) -> Any:
    """A ``zenoh.Config``: explicit endpoints, gossip scouting off, authentication as given.

    ``options``: any other Zenoh config entries (``path: value``), applied last.
    """
    import zenoh

    entries: dict[str, Any] = {
        "mode": mode,
        "listen/endpoints": list(listen),
        "connect/endpoints": list(connect),
        "scouting/multicast/enabled": multicast_scouting,
        "scouting/gossip/enabled": False,
    }
    if user is not None or password_file is not None:
        if user is None or password_file is None:
            raise ZenohSetupError("zenoh.user/zenoh.password_file: give both or neither")
        entries["transport/auth/usrpwd/user"] = user
        entries["transport/auth/usrpwd/password"] = _read(password_file, "zenoh.password_file").strip()
    if password_dictionary_file is not None:
        _read(password_dictionary_file, "zenoh.password_dictionary_file")
        entries["transport/auth/usrpwd/dictionary_file"] = password_dictionary_file
    tls = (tls_root_ca, tls_certificate, tls_private_key)
    if any(v is not None for v in tls):
        if any(v is None for v in tls):
            raise ZenohSetupError(
                "zenoh TLS is mutual: give tls_root_ca, tls_certificate and tls_private_key together"
            )
        for name, value in zip(("tls_root_ca", "tls_certificate", "tls_private_key"), tls):
            _read(value, f"zenoh.{name}")
        entries.update(
            {
                "transport/link/tls/root_ca_certificate": tls_root_ca,
                "transport/link/tls/listen_certificate": tls_certificate,
                "transport/link/tls/listen_private_key": tls_private_key,
                "transport/link/tls/connect_certificate": tls_certificate,
                "transport/link/tls/connect_private_key": tls_private_key,
                "transport/link/tls/enable_mtls": True,
            }
        )
    entries.update(options or {})
    conf = zenoh.Config()
    for key, value in entries.items():
        try:
            conf.insert_json5(key, json.dumps(value))
        except Exception as exc:  # zenoh.ZError: unknown key or bad value
            raise ZenohSetupError(f"zenoh: {key} = {value!r} rejected by Zenoh ({exc})") from None
    return conf


def open_session(conf: Any, listen: Sequence[str] = ()) -> Any:
    """``zenoh.open(conf)``, Zenoh's errors (bad endpoint, port in use) turned into one line."""
    import zenoh

    try:
        return zenoh.open(conf)
    except Exception as exc:  # zenoh.ZError
        raise ZenohSetupError(f"zenoh: cannot open a session (listen {list(listen)}): {exc}") from None


def _read(path: str, name: str) -> str:
    try:
        return Path(path).read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ZenohSetupError(
            f"{name}: cannot read {path} ({getattr(exc, 'strerror', None) or exc})"
        ) from None


def load_fleet_key(path: str | None) -> bytes | None:
    """The fleet's payload-signing key from its file (:mod:`uavlds.keyfile`), None without one."""
    if path is None:
        return None
    try:
        return read_key_file(path, "fleet key (zenoh.fleet_key)")
    except KeyFileError as exc:
        raise ZenohSetupError(str(exc)) from None


# ---------------------------------------------------------------------------------------------
# Who can reach the session: the exposure rule
# ---------------------------------------------------------------------------------------------


def is_loopback(endpoint: str) -> bool:
    """Whether a Zenoh endpoint (``tcp/127.0.0.1:7447``, ``tls/localhost:7447``, ``udp/[::1]:7``)
    stays on this machine. Unparseable ones, ``0.0.0.0`` and host names other than localhost do not."""
    proto, _, rest = endpoint.partition("/")
    if proto.startswith("unixsock"):
        return True
    locator = rest.split("#", 1)[0].split("?", 1)[0]
    host = locator.rpartition(":")[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_exposure(
    listen: Sequence[str],
    connect: Sequence[str],
    multicast_scouting: bool,
    transport_auth: bool,
    signed: bool,
    insecure: bool,
) -> None:
    """Refuse a session reachable beyond loopback without transport authentication and a fleet key."""
    exposed = [ep for ep in (*listen, *connect) if not is_loopback(ep)]
    if multicast_scouting:
        exposed.append("multicast scouting")
    if not exposed or insecure:
        return
    missing = []
    if not transport_auth:
        missing.append("transport authentication (mutual TLS or user-password)")
    if not signed:
        missing.append("a fleet key (payload signing)")
    if missing:
        raise ZenohSetupError(
            f"Zenoh reaches beyond loopback ({', '.join(exposed[:3])}) without "
            f"{' and '.join(missing)}: configure them, or pass --insecure to accept forged peers and worlds"
        )


# ---------------------------------------------------------------------------------------------
# Command-line options (the same in every program that opens a fleet session)
# ---------------------------------------------------------------------------------------------

SECURITY_OPTIONS = {
    "zenoh_user": ("user", "user name for Zenoh user-password authentication"),
    "zenoh_password_file": ("password_file", "file holding that user's password"),
    "zenoh_password_dictionary": (
        "password_dictionary_file",
        "listening side: file of user:password lines it accepts",
    ),
    "zenoh_tls_root_ca": ("tls_root_ca", "mutual TLS: the fleet CA certificate (tls/HOST:PORT endpoints)"),
    "zenoh_tls_certificate": ("tls_certificate", "mutual TLS: this node's certificate (signed by that CA)"),
    "zenoh_tls_private_key": ("tls_private_key", "mutual TLS: this node's private key"),
    "fleet_key": ("fleet_key", "payload signing: HMAC-SHA256 key file (64 hex digits or a passphrase)"),
}
"""argparse dest -> (ZenohConfig field, help)."""


def add_security_arguments(p: argparse.ArgumentParser) -> None:
    """``--zenoh-user``, ``--zenoh-password-file``, ..., ``--fleet-key FILE``, ``--insecure``."""
    for dest, (_, text) in SECURITY_OPTIONS.items():
        p.add_argument(
            "--" + dest.replace("_", "-"),
            dest=dest,
            metavar="NAME" if dest == "zenoh_user" else "FILE",
            help=text,
        )
    p.add_argument(
        "--insecure",
        action="store_true",
        default=None,
        help="allow Zenoh beyond loopback without authentication and signing (anyone reachable can forge peers)",
    )


def security_from_arguments(args: argparse.Namespace) -> dict[str, Any]:
    """The options given on the command line as ZenohConfig fields (only those given)."""
    out = {field: getattr(args, dest) for dest, (field, _) in SECURITY_OPTIONS.items() if getattr(args, dest)}
    if args.insecure:
        out["insecure"] = True
    return out
