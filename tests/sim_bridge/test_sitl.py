"""ArduPilot's JSON physics protocol and the SITL launchers.

SITL itself is absent here: the JSON backend is tested over a real UDP socket with a scripted
sender playing SITL's side (packets built from the documented layout, not from our encoder),
and the launcher with a stand-in executable that records its arguments and waits to be killed.
"""

from __future__ import annotations

import json
import os
import socket
import struct
import sys
import time
from pathlib import Path

import pytest

from sim_bridge.airframe import GeoOrigin
from sim_bridge.sitl import (
    ARDUPILOT_HOWTO,
    SERVO_PACKET_16_SIZE,
    SERVO_PACKET_32_SIZE,
    JsonBackend,
    Launcher,
    ServoPacket,
    SitlError,
    ardupilot_instances,
    encode_state,
    find_binary,
    px4_instances,
)


def documented_packet(frame_count: int, pwm: list[int], frame_rate: int = 1000) -> bytes:
    """SIM_JSON's servo_packet_16/32, written out by hand from the readme: magic, rate, count, pwm."""
    magic = 18458 if len(pwm) == 16 else 29569
    return struct.pack("<HHI", magic, frame_rate, frame_count) + b"".join(struct.pack("<H", p) for p in pwm)


def test_servo_packet_layout_16_and_32_channels():
    assert SERVO_PACKET_16_SIZE == 40 and SERVO_PACKET_32_SIZE == 72
    raw16 = documented_packet(7, [1000 + 10 * k for k in range(16)], 400)
    pkt = ServoPacket.decode(raw16)
    assert (pkt.frame_rate, pkt.frame_count, pkt.pwm[0], pkt.pwm[15]) == (400, 7, 1000, 1150)
    assert pkt.encode() == raw16
    raw32 = documented_packet(8, [1500] * 32)
    assert ServoPacket.decode(raw32).pwm == (1500,) * 32
    assert ServoPacket.decode(raw32).encode() == raw32
    assert ServoPacket(400, 1, (1000, 1500, 2000, 2500) + (0,) * 12).motor_commands() == [0.0, 0.5, 1.0, 1.0]


@pytest.mark.parametrize(
    "raw",
    [
        b"",
        b"\x1a\x48",
        struct.pack("<HHI", 1234, 400, 1) + bytes(32),  # wrong magic
        documented_packet(1, [1500] * 16)[:-2],  # truncated
        struct.pack("<HHI", 29569, 400, 1) + bytes(32),  # 32-channel magic with 16 channels
    ],
)
def test_servo_packet_rejects_bad_datagrams(raw):
    with pytest.raises(ValueError):
        ServoPacket.decode(raw)


def test_state_frame_is_compact_json_between_newlines():
    frame = encode_state(
        1.5, (0.1, 0.2, 0.3), (0.0, 0.0, -9.8), (1.0, 2.0, -3.0), (0.5, 0.0, 0.0), (0.0, 0.0, 1.0)
    )
    assert frame.startswith(b"\n") and frame.endswith(b"\n")
    body = frame.strip(b"\n")
    assert b" " not in body and b"\n" not in body
    doc = json.loads(body)
    assert doc == {
        "timestamp": 1.5,
        "imu": {"gyro": [0.1, 0.2, 0.3], "accel_body": [0.0, 0.0, -9.8]},
        "position": [1.0, 2.0, -3.0],
        "velocity": [0.5, 0.0, 0.0],
        "attitude": [0.0, 0.0, 1.0],
    }


def test_json_backend_over_udp_with_a_scripted_sitl():
    backend = JsonBackend(GeoOrigin(), (2.0, -4.0, 0.0), port=0)
    sitl = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sitl.settimeout(0.0)
    addr = ("127.0.0.1", backend.port)

    def exchange(frame_count: int, pwm: int) -> dict:
        sitl.sendto(documented_packet(frame_count, [pwm] * 4 + [0] * 12, frame_rate=1000), addr)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            backend.poll()
            try:
                data = sitl.recv(65536)
            except BlockingIOError:
                time.sleep(0.001)
                continue
            assert data.startswith(b"\n") and data.endswith(b"\n")
            return json.loads(data)
        raise TimeoutError("no state from the backend")

    try:
        first = exchange(1, 1000)
        assert first["timestamp"] == pytest.approx(0.001)
        assert first["position"][:2] == pytest.approx([2.0, -4.0], abs=1e-3)  # NED from the world origin
        # a repeated frame is answered without stepping
        assert exchange(1, 1000)["timestamp"] == first["timestamp"]
        for k in range(2, 201):  # 0.2 s at rest on the skids: the accelerometer reads -g
            state = exchange(k, 1000)
        assert state["imu"]["accel_body"] == pytest.approx([0.0, 0.0, -9.80665], abs=0.05)
        # full throttle for 1.3 s of SITL frames: the airframe climbs
        for k in range(201, 1502):
            state = exchange(k, 1900)
        assert state["timestamp"] == pytest.approx(1.501, abs=1e-6)
        assert state["position"][2] < -1.0 and state["velocity"][2] < -0.5
        assert backend.stats["frames"] == 1501 and backend.stats["duplicates"] == 1
        # frame count going backwards: SITL restarted -> the airframe is back on the ground
        restarted = exchange(1, 1000)
        assert restarted["timestamp"] == pytest.approx(0.001)
        assert restarted["position"][2] > -0.2
        assert backend.stats["restarts"] == 1
        # garbage is counted, never answered, never fatal
        sitl.sendto(b"not a servo packet", addr)
        backend.poll()
        assert backend.stats["bad"] == 1
        assert exchange(2, 1000)["timestamp"] == pytest.approx(0.002)
    finally:
        sitl.close()
        backend.close()


def test_missing_binary_says_how_to_get_it(tmp_path):
    with pytest.raises(SitlError, match="waf configure --board sitl"):
        find_binary("ardupilot", str(tmp_path / "arducopter"))
    with pytest.raises(SitlError, match="make px4_sitl"):
        find_binary("px4", str(tmp_path / "px4"))
    assert "./waf copter" in ARDUPILOT_HOWTO


def test_ardupilot_instances_dirs_ports_home_params(tmp_path):
    origin = GeoOrigin(47.0, 8.0, 400.0)
    insts = ardupilot_instances(Path("/opt/arducopter"), 3, tmp_path, origin)
    assert [i.mavlink for i in insts] == [f"tcp:127.0.0.1:{5760 + 10 * k}" for k in range(3)]
    assert [i.json_port for i in insts] == [9002, 9012, 9022]
    assert len({i.workdir for i in insts}) == 3 and all(i.workdir.is_dir() for i in insts)
    argv = insts[2].argv
    assert argv[argv.index("-I") + 1] == "2"
    assert argv[argv.index("--model") + 1] == "JSON:127.0.0.1"
    assert argv[argv.index("--home") + 1] == "47.0,8.0,400.0,0"
    params = (insts[2].workdir / "uavlds.parm").read_text()
    assert "SYSID_THISMAV 3\n" in params and "FS_THR_ENABLE 0\n" in params


def test_px4_instances(tmp_path):
    build = tmp_path / "build" / "bin"  # a build whose client links were lost (plain files)
    build.mkdir(parents=True)
    for name in ("px4", "px4-param", "px4-commander", "px4-alias.sh"):
        (build / name).write_text("px4")
    insts = px4_instances(
        build / "px4", 2, tmp_path, GeoOrigin(47.0, 8.0, 400.0), 4.0, [5, 7], {"COM_DISARM_LAND": -1}
    )
    assert [i.mavlink for i in insts] == ["udpin:127.0.0.1:14545", "udpin:127.0.0.1:14547"]
    inst = insts[1]
    assert inst.argv[1:3] == ["-i", "7"] and inst.argv[inst.argv.index("-w") + 1] == str(inst.workdir)
    assert inst.argv[inst.argv.index("-d") + 1] == str(tmp_path / "build" / "etc")
    bin_dir = inst.workdir / "bin"
    assert Path(inst.argv[0]) == bin_dir / "px4"  # PATH starts with the server's directory
    assert (bin_dir / "px4-param").resolve() == (build / "px4").resolve()
    assert (bin_dir / "px4-alias.sh").resolve() == (build / "px4-alias.sh").resolve()
    params = (bin_dir / "px4-rc.params").read_text().splitlines()
    assert "param set COM_RCL_EXCEPT 4" in params and "param set COM_OBL_RC_ACT 5" in params
    assert "param set COM_OF_LOSS_T 4.0" in params  # 1 s of wall time at 4x
    assert params[-1] == "param set COM_DISARM_LAND -1"
    assert "param set SIH_LOC_LAT0 470000000" in params and "param set SIH_LOC_H0 400.0" in params
    assert inst.env == {"PX4_SYS_AUTOSTART": "10040", "PX4_SIMULATOR": "sihsim", "PX4_SIM_SPEED_FACTOR": "4"}
    assert inst.leftovers == [Path("/tmp/px4-sock-7"), Path("/tmp/px4_lock-7")]
    links = (bin_dir / "px4-rc.mavlink").read_text()  # found on PATH before PX4's own
    assert "-m onboard -o $offboard_remote" in links and "-s GLOBAL_POSITION_INT -r 10" in links
    with pytest.raises(SitlError, match="numbered 0-9"):
        px4_instances(build / "px4", 1, tmp_path, GeoOrigin(), indices=[10])


def test_launcher_stays_parent_and_stops_children(tmp_path):
    # stand-in for a SITL binary (mock: no SITL here): records its argv and cwd, then sleeps
    fake = tmp_path / "arducopter"
    fake.write_text(
        f"#!{sys.executable}\n"
        "import json, os, sys, time\n"
        "open('args.json', 'w').write(json.dumps({'argv': sys.argv[1:], 'cwd': os.getcwd()}))\n"
        "time.sleep(60)\n"
    )
    fake.chmod(0o755)
    binary = find_binary("ardupilot", str(fake))
    insts = ardupilot_instances(binary, 2, tmp_path / "work", GeoOrigin())
    launcher = Launcher(insts)
    launcher.start()
    try:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not all((i.workdir / "args.json").exists() for i in insts):
            time.sleep(0.05)
        for inst in insts:
            rec = json.loads((inst.workdir / "args.json").read_text())
            assert rec["cwd"] == str(inst.workdir)
            assert rec["argv"][:2] == ["-I", str(inst.index)]
        assert launcher.alive() == [True, True]
    finally:
        launcher.stop(timeout_s=5)
    assert launcher.alive() == [False, False]
    assert all(os.path.exists(i.workdir / "sitl.log") for i in insts)
