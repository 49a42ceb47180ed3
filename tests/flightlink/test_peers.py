"""Zenoh peers on loopback: real sessions, explicit endpoints, scouting off."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest
from flhelpers import free_port, wait_for

from flightlink.config import ZenohConfig
from flightlink.errors import FlightlinkConfigError
from flightlink.peers import FleetLink, open_session, with_loopback_defaults, zenoh_config
from uavlds import wire


@pytest.fixture
def pair() -> Iterator[tuple[FleetLink, FleetLink, int]]:
    port = free_port()
    a = FleetLink(ZenohConfig(listen=(f"tcp/127.0.0.1:{port}",)), "t", 0)
    b = FleetLink(ZenohConfig(connect=(f"tcp/127.0.0.1:{port}",)), "t", 1)
    try:
        yield a, b, port
    finally:
        b.close()
        a.close()


def state(vid: int, seq: int, x: float = 1.0) -> wire.VehicleState:
    return wire.VehicleState(vid, seq, 0.5 * seq, (x, 2.0, 3.0), (0.1, 0.0, 0.0), 1)


def test_states_and_liveliness_cross(pair) -> None:
    a, b, _ = pair
    assert wait_for(lambda: 1 in a.alive and 0 in b.alive)
    assert wait_for(lambda: (b.publish(state(1, 1)), 1 in a.peers())[1])
    heard = a.peers()[1]
    assert heard.value.pos_enu_u == (1.0, 2.0, 3.0) and heard.value.cargo == 1
    assert time.monotonic() - heard.wall < 5.0
    a.publish(state(0, 7))
    assert wait_for(lambda: 0 in b.peers())
    assert a.counters["state_own_id"] == 0 and 0 not in a.peers()  # our own state does not come back
    b.session.put(wire.vehicle_state_key("t", 0), state(0, 8).encode())  # a second "vehicle 0"
    assert wait_for(lambda: a.counters["state_own_id"] == 1)


def test_peer_process_loss_drops_the_liveliness_token(pair) -> None:
    a, b, _ = pair
    assert wait_for(lambda: 1 in a.alive)
    b.close()
    assert wait_for(lambda: 1 not in a.alive)


def test_malformed_payloads_are_dropped_and_counted(pair) -> None:
    a, b, _ = pair
    assert wait_for(lambda: 1 in a.alive)
    s = b.session
    bad = [
        (wire.vehicle_state_key("t", 1), b"garbage"),
        (wire.vehicle_state_key("t", 1), b"XX" + state(1, 1).encode()[2:]),  # bad magic
        (wire.vehicle_state_key("t", 2), state(1, 1).encode()),  # id of the key != payload's
        (wire.world_state_key("t"), b"{not json"),
        (wire.world_state_key("t"), b'{"v": 99}'),
    ]
    for key, payload in bad:
        s.put(key, payload)
    assert wait_for(
        lambda: (
            a.counters["state_malformed"] >= 2
            and a.counters["state_foreign"] >= 1
            and a.counters["world_malformed"] >= 2
        )
    )
    assert a.peers() == {} and a.world() is None
    # and a good one still gets through afterwards
    snap = wire.WorldSnapshot(
        1.0, 0, 3, ((0, 0, 0), (1, 1, 0)), None, None, (), phase="staging", spawn={0: (1, 1, 4)}
    )
    assert wait_for(lambda: (s.put(wire.world_state_key("t"), snap.encode()), a.world() is not None)[1])
    assert a.world().value.spawn == {0: (1.0, 1.0, 4.0)}


def test_duplicate_state_is_counted_once(pair) -> None:
    a, b, _ = pair
    assert wait_for(lambda: (b.publish(state(1, 3)), 1 in a.peers())[1])
    n = a.counters["state_ok"]
    for _ in range(3):
        b.publish(state(1, 3))
    assert wait_for(lambda: a.counters["state_duplicate"] >= 3)
    assert a.counters["state_ok"] == n


def test_other_fleet_is_not_heard() -> None:
    port = free_port()
    a = FleetLink(ZenohConfig(listen=(f"tcp/127.0.0.1:{port}",)), "red", 0)
    b = FleetLink(ZenohConfig(connect=(f"tcp/127.0.0.1:{port}",)), "blue", 1)
    try:
        assert not wait_for(lambda: (b.publish(state(1, 1)), bool(a.peers()) or bool(a.alive - {0}))[1], 1.5)
    finally:
        b.close()
        a.close()


def test_security_options_are_passed_through(tmp_path) -> None:
    pw = tmp_path / "pw"
    pw.write_text("s3cret\n")
    for name in ("ca.pem", "me.pem", "me.key"):
        (tmp_path / name).write_text("x")
    cfg = ZenohConfig(
        user="uav",
        password_file=str(pw),
        tls_root_ca=str(tmp_path / "ca.pem"),
        tls_certificate=str(tmp_path / "me.pem"),
        tls_private_key=str(tmp_path / "me.key"),
        options={"transport/unicast/max_links": 2},
    )
    text = str(zenoh_config(cfg))
    for needle in ("s3cret", "ca.pem", "me.key", "connect_certificate", "enable_mtls", "max_links"):
        assert needle in text, needle


def test_bad_options_name_the_entry(tmp_path) -> None:
    with pytest.raises(FlightlinkConfigError, match="zenoh: transport/nonsense"):
        zenoh_config(ZenohConfig(options={"transport/nonsense": 1}))
    with pytest.raises(FlightlinkConfigError, match="give both or neither"):
        zenoh_config(ZenohConfig(user="x"))
    with pytest.raises(FlightlinkConfigError, match="TLS is mutual"):  # a CA alone is not authentication
        zenoh_config(ZenohConfig(tls_root_ca=str(tmp_path)))
    with pytest.raises(FlightlinkConfigError, match="zenoh.password_file: cannot read"):
        zenoh_config(ZenohConfig(user="x", password_file=str(tmp_path / "missing")))
    with pytest.raises(Exception, match="cannot open a session"):
        open_session(ZenohConfig(listen=("tcp/999.1.1.1:1",)))


def test_loopback_defaults_form_a_full_mesh() -> None:
    cfg = with_loopback_defaults(ZenohConfig(), 1, 3)
    assert cfg.listen == ("tcp/127.0.0.1:7451",)
    assert cfg.connect == ("tcp/127.0.0.1:7447", "tcp/127.0.0.1:7450", "tcp/127.0.0.1:7452")
    given = ZenohConfig(connect=("tcp/10.0.0.1:7447",), mode="client")
    assert with_loopback_defaults(given, 1, 3) is given


def _heard(listener: FleetLink, talker: FleetLink, vid: int, timeout_s: float) -> bool:
    return wait_for(lambda: (talker.publish(state(vid, 1)), vid in listener.peers())[1], timeout_s, 0.05)


def test_user_password_authentication(tmp_path) -> None:
    (tmp_path / "dict").write_text("uav:s3cret\n")
    (tmp_path / "pw").write_text("s3cret\n")
    (tmp_path / "bad").write_text("guess\n")
    port = free_port()
    ep = (f"tcp/127.0.0.1:{port}",)
    auth = {"user": "uav", "password_file": str(tmp_path / "pw")}
    a = FleetLink(ZenohConfig(listen=ep, password_dictionary_file=str(tmp_path / "dict"), **auth), "t", 0)
    links = [
        FleetLink(ZenohConfig(connect=ep, **auth), "t", 1),
        FleetLink(ZenohConfig(connect=ep, user="uav", password_file=str(tmp_path / "bad")), "t", 2),
        FleetLink(ZenohConfig(connect=ep), "t", 3),
    ]
    try:
        assert _heard(a, links[0], 1, 10)
        assert not _heard(a, links[1], 2, 1.5)  # wrong password
        assert not _heard(a, links[2], 3, 0.5)  # no credentials
    finally:
        for link in links:
            link.close()
        a.close()


def _openssl(d, *args: str) -> None:
    import subprocess

    subprocess.run(["openssl", *args], cwd=d, check=True, capture_output=True, timeout=60)


def _ca(d, name: str) -> None:
    _openssl(d, "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{name}.key", "-out", f"{name}.pem",
             "-days", "2", "-subj", f"/CN={name}")  # fmt: skip


def _node(d, name: str, ca: str) -> None:
    _openssl(d, "req", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{name}.key", "-out", f"{name}.csr",
             "-subj", "/CN=localhost")  # fmt: skip
    (d / "ext.cnf").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    _openssl(d, "x509", "-req", "-in", f"{name}.csr", "-CA", f"{ca}.pem", "-CAkey", f"{ca}.key", "-CAcreateserial",
             "-out", f"{name}.pem", "-days", "2", "-extfile", "ext.cnf")  # fmt: skip


@pytest.fixture
def certs(tmp_path):
    """The fleet CA with two node certificates for localhost, and a stranger CA's node (openssl)."""
    import shutil

    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed")
    _ca(tmp_path, "ca")
    _node(tmp_path, "node", "ca")
    _node(tmp_path, "peer", "ca")
    _ca(tmp_path, "stranger-ca")
    _node(tmp_path, "stranger", "stranger-ca")
    return tmp_path


def test_tls_is_mutual(certs) -> None:
    """A node with a certificate of the fleet CA connects; one holding only the public CA
    certificate (server-authenticated TLS, the audit's forger) or a stranger CA's does not."""
    import zenoh

    port = free_port()
    ep = (f"tls/localhost:{port}",)

    def node(name: str, ca: str = "ca", **kw) -> ZenohConfig:
        files = {
            "tls_certificate": f"{name}.pem",
            "tls_private_key": f"{name}.key",
            "tls_root_ca": f"{ca}.pem",
        }
        return ZenohConfig(**{k: str(certs / v) for k, v in files.items()}, **kw)

    a = FleetLink(node("node", listen=ep), "t", 0)
    member = FleetLink(node("peer", connect=ep), "t", 1)
    stranger = FleetLink(node("stranger", "stranger-ca", connect=ep), "t", 2)
    conf = zenoh.Config()  # server-authenticated TLS only: the CA certificate, no client certificate
    for key, value in (("mode", '"peer"'), ("connect/endpoints", f'["{ep[0]}"]'),
                       ("scouting/multicast/enabled", "false"),
                       ("transport/link/tls/root_ca_certificate", f'"{certs / "ca.pem"}"')):  # fmt: skip
        conf.insert_json5(key, value)
    forger = FleetLink(ZenohConfig(), "t", 3, session=zenoh.open(conf))
    try:
        assert _heard(a, member, 1, 10)
        assert not _heard(a, stranger, 2, 1.5)
        assert not _heard(a, forger, 3, 1.5)
    finally:
        for link in (forger, stranger, member, a):
            link.close()
