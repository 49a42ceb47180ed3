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
    cfg = ZenohConfig(
        user="uav",
        password_file=str(pw),
        tls_root_ca="/etc/ca.pem",
        tls_certificate="/etc/me.pem",
        tls_private_key="/etc/me.key",
        tls_mutual=True,
        options={"transport/unicast/max_links": 2},
    )
    conf = zenoh_config(cfg)
    text = str(conf)
    for needle in ("s3cret", "/etc/ca.pem", "/etc/me.key", "enable_mtls", "max_links"):
        assert needle in text, needle


def test_bad_options_name_the_entry(tmp_path) -> None:
    with pytest.raises(FlightlinkConfigError, match="zenoh: transport/nonsense"):
        zenoh_config(ZenohConfig(options={"transport/nonsense": 1}))
    with pytest.raises(FlightlinkConfigError, match="give both or neither"):
        zenoh_config(ZenohConfig(user="x"))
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


@pytest.fixture
def certs(tmp_path):
    """A CA and a node certificate for localhost (openssl), for TLS endpoints."""
    import shutil
    import subprocess

    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed")
    d = tmp_path

    def run(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=d, check=True, capture_output=True, timeout=60)

    run(
        "req",
        "-x509",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        "ca.key",
        "-out",
        "ca.pem",
        "-days",
        "2",
        "-subj",
        "/CN=test-ca",
    )
    run(
        "req",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        "node.key",
        "-out",
        "node.csr",
        "-subj",
        "/CN=localhost",
    )
    (d / "ext.cnf").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    run("x509", "-req", "-in", "node.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial", "-out", "node.pem", "-days", "2", "-extfile", "ext.cnf")  # fmt: skip
    return d


def test_tls_endpoints(certs) -> None:
    port = free_port()
    ep = (f"tls/localhost:{port}",)
    node = {"tls_certificate": str(certs / "node.pem"), "tls_private_key": str(certs / "node.key")}
    a = FleetLink(ZenohConfig(listen=ep, tls_root_ca=str(certs / "ca.pem"), **node), "t", 0)
    trusted = FleetLink(ZenohConfig(connect=ep, tls_root_ca=str(certs / "ca.pem")), "t", 1)
    untrusted = FleetLink(ZenohConfig(connect=ep), "t", 2)  # does not know the CA: no connection
    try:
        assert _heard(a, trusted, 1, 10)
        assert not _heard(a, untrusted, 2, 1.5)
    finally:
        untrusted.close()
        trusted.close()
        a.close()
