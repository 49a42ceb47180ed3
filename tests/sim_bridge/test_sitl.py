"""ArduPilot's JSON physics protocol and the SITL launchers.

The JSON backend is tested over a real UDP socket with a scripted sender playing SITL's side
(packets built from the documented layout, not from our encoder); the launcher's command lines,
port checks, death reports and clean-up with a stand-in executable that records its arguments
or exits as SITL does (fast, and independent of a SITL binary). Real ArduCopter SITL flies in
test_ardupilot_sitl.py.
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
from sitl_helpers import sitl

from sim_bridge.sitl import (
    ARDUPILOT_HOWTO,
    ARDUPILOT_JSON_AIRFRAME,
    ARDUPILOT_TRACKING,
    ARDUPILOT_UNATTENDED,
    LOCKSTEP_SLACK_S,
    PX4_TRACKING,
    SERVO_PACKET_16_SIZE,
    SERVO_PACKET_32_SIZE,
    JsonBackend,
    Launcher,
    ServoPacket,
    SitlError,
    ardupilot_instances,
    ardupilot_ports,
    encode_state,
    find_binary,
    find_copter_parm,
    first_free_ardupilot_index,
    ports_in_use,
    px4_instances,
    serve_in_step,
)
from uavlds.geodesy import GeoOrigin

pytestmark = sitl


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
    backend = JsonBackend(GeoOrigin(), (2.0, -4.0, 0.0), port=0, physics_hz=1000)
    sitl = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sitl.settimeout(0.0)
    addr = ("127.0.0.1", backend.port)

    def exchange(frame_count: int, pwm: int) -> dict:
        # the suggested rate varies as real SITL's does (1200, then what it measures): no reset
        rate = 1200 if frame_count % 3 else 401
        sitl.sendto(documented_packet(frame_count, [pwm] * 4 + [0] * 12, frame_rate=rate), addr)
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
        assert backend.stats["restarts"] == 0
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


def test_json_instances_share_one_clock_however_fast_each_asks():
    """Two scripted SITL instances, one sending its next frame as soon as it is answered and one
    at a fifth of that rate: served in step, the fast one waits, and their clocks stay within
    the slack of each other (answered as they asked, the fast one ran five times ahead)."""
    backends = [JsonBackend(GeoOrigin(), (0.0, 0.0, 0.0), port=0, physics_hz=1000) for _ in range(2)]
    sitls = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    frames, waiting, widest = [0, 0], [False, False], 0.0
    try:
        for s in sitls:
            s.setblocking(False)
        for tick in range(1500):
            for i, (s, b) in enumerate(zip(sitls, backends)):
                try:
                    s.recv(65536)
                    waiting[i] = False
                except BlockingIOError:
                    pass
                if not waiting[i] and (i == 0 or tick % 5 == 0):  # SITL sends once answered
                    frames[i] += 1
                    s.sendto(documented_packet(frames[i], [1000] * 16), ("127.0.0.1", b.port))
                    waiting[i] = True
            serve_in_step(backends, 0.001)
            widest = max(widest, abs(backends[0].time_s - backends[1].time_s))
        assert backends[1].time_s > 0.2  # both went on
        assert widest <= LOCKSTEP_SLACK_S + 0.0011  # one frame may pass the slack
        assert backends[0].time_s < 1.5 * backends[1].time_s
        assert serve_in_step([], 0.01) == 0  # no JSON vehicle (PX4, ArduPilot's own model): it only waits
    finally:
        for s in sitls:
            s.close()
        for b in backends:
            b.close()


def fake_binary(folder: Path, body: str, parm: bool = True) -> Path:
    """A stand-in executable (a Python script) named arducopter, with a copter.parm beside it."""
    folder.mkdir(parents=True, exist_ok=True)
    exe = folder / "arducopter"
    exe.write_text(f"#!{sys.executable}\n" + body)
    exe.chmod(0o755)
    if parm:
        (folder / "copter.parm").write_text("FRAME_TYPE 0\n")
    return exe


def test_missing_or_wrong_binary_says_how_to_get_it(tmp_path):
    with pytest.raises(SitlError, match="(?s)no such file.*waf configure --board sitl"):
        find_binary("ardupilot", str(tmp_path / "arducopter"))
    with pytest.raises(SitlError, match="make px4_sitl"):
        find_binary("px4", str(tmp_path / "px4"))
    assert "./waf copter" in ARDUPILOT_HOWTO
    plain = tmp_path / "plain"
    plain.write_text("not a program")
    with pytest.raises(SitlError, match="not executable"):
        find_binary("ardupilot", str(plain))


def test_copter_parm_beside_the_binary_or_in_its_source_tree(tmp_path):
    tree = tmp_path / "ardupilot"
    exe = fake_binary(tree / "build" / "sitl" / "bin", "", parm=False)
    with pytest.raises(SitlError, match="copter.parm is neither beside it nor in its source tree"):
        find_copter_parm(exe)
    in_tree = tree / "Tools" / "autotest" / "default_params" / "copter.parm"
    in_tree.parent.mkdir(parents=True)
    in_tree.write_text("FRAME_TYPE 0\n")
    assert find_copter_parm(exe) == in_tree.resolve()
    beside = exe.parent / "copter.parm"
    beside.write_text("FRAME_TYPE 0\n")
    assert find_copter_parm(exe) == beside.resolve()


def test_ardupilot_instances_dirs_ports_home_params(tmp_path):
    exe = fake_binary(tmp_path / "bin", "")
    origin = GeoOrigin(47.0, 8.0, 400.0)
    starts = [(0.0, 0.0, 0.0), (2.0, 0.0, 0.0), (0.0, -2.0, 0.0)]
    insts = ardupilot_instances(exe, 3, tmp_path / "w", origin, first_index=20, starts_ned_m=starts)
    assert [i.index for i in insts] == [20, 21, 22]
    assert [i.mavlink for i in insts] == [f"tcp:127.0.0.1:{5760 + 10 * k}" for k in (20, 21, 22)]
    assert [i.json_port for i in insts] == [9202, 9212, 9222]
    assert insts[1].ports == [("tcp", 5970), ("tcp", 5971), ("tcp", 5972), ("tcp", 5973)]
    assert len({i.workdir for i in insts}) == 3 and all(i.workdir.is_dir() for i in insts)
    argv = insts[2].argv
    assert argv[argv.index("-I") + 1] == "22" and "-w" in argv
    assert argv[argv.index("--model") + 1] == "JSON:127.0.0.1"
    assert argv[argv.index("--sysid") + 1] == "3"
    # each vehicle's home is its start: 2 m north of the origin for vehicle 1
    lat, lon, alt, hdg = (float(x) for x in insts[1].argv[insts[1].argv.index("--home") + 1].split(","))
    assert origin.to_ned(lat, lon, alt) == pytest.approx((2.0, 0.0, 0.0), abs=1e-3) and hdg == 0
    assert insts[1].home == GeoOrigin(lat, lon, alt)
    # ArduPilot's copter.parm first, ours after it (later files win)
    defaults = argv[argv.index("--defaults") + 1].split(",")
    assert defaults == [str((exe.parent / "copter.parm").resolve()), str(insts[2].workdir / "uavlds.parm")]
    params = dict(line.split() for line in (insts[2].workdir / "uavlds.parm").read_text().splitlines())
    assert params["SYSID_THISMAV"] == "3" and params["FS_THR_ENABLE"] == "0"
    assert params["MOT_THST_HOVER"] == "0.49" and params["FRAME_TYPE"] == "1"  # our JSON airframe


def test_ardupilots_own_model_keeps_its_own_tuning(tmp_path):
    exe = fake_binary(tmp_path / "bin", "")
    (inst,) = ardupilot_instances(exe, 1, tmp_path / "w", GeoOrigin(), json_host=None)
    assert inst.argv[inst.argv.index("--model") + 1] == "+" and inst.json_port is None
    params = dict(line.split() for line in (inst.workdir / "uavlds.parm").read_text().splitlines())
    assert not set(params) & set(ARDUPILOT_JSON_AIRFRAME)  # copter.parm's MOT_THST_HOVER etc. stay
    assert set(ARDUPILOT_UNATTENDED) <= set(params)
    assert {k: float(params[k]) for k in ARDUPILOT_TRACKING} == ARDUPILOT_TRACKING  # the policy's response
    (stock,) = ardupilot_instances(exe, 1, tmp_path / "s", GeoOrigin(), json_host=None, tuning="stock")
    params = dict(line.split() for line in (stock.workdir / "uavlds.parm").read_text().splitlines())
    assert not set(params) & set(ARDUPILOT_TRACKING) and set(ARDUPILOT_UNATTENDED) <= set(params)


def test_px4_instances(tmp_path):
    build = tmp_path / "build" / "bin"  # a build whose client links were lost (plain files)
    build.mkdir(parents=True)
    for name in ("px4", "px4-param", "px4-commander", "px4-alias.sh"):
        (build / name).write_text("px4")
    insts = px4_instances(
        build / "px4",
        2,
        tmp_path,
        GeoOrigin(47.0, 8.0, 400.0),
        4.0,
        [5, 7],
        {"COM_DISARM_LAND": -1},
        "tracking",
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
    assert params[-1] == "param set COM_DISARM_LAND -1"  # extra parameters last: they win
    assert {f"param set {k} {v}" for k, v in PX4_TRACKING.items()} <= set(params)
    (default,) = px4_instances(build / "px4", 1, tmp_path / "d", GeoOrigin())  # PX4's default: tracking
    assert "param set MPC_XY_VEL_I_ACC 1.5" in (default.workdir / "bin" / "px4-rc.params").read_text()
    (stock,) = px4_instances(build / "px4", 1, tmp_path / "s", GeoOrigin(), tuning="stock")
    assert "MPC_XY_VEL_I_ACC" not in (stock.workdir / "bin" / "px4-rc.params").read_text()
    assert "param set SIH_LOC_LAT0 470000000" in params and "param set SIH_LOC_H0 400.0" in params
    assert inst.env == {"PX4_SYS_AUTOSTART": "10040", "PX4_SIMULATOR": "sihsim", "PX4_SIM_SPEED_FACTOR": "4"}
    assert inst.leftovers == [Path("/tmp/px4-sock-7"), Path("/tmp/px4_lock-7")]
    links = (bin_dir / "px4-rc.mavlink").read_text()  # found on PATH before PX4's own
    assert "-m onboard -o $offboard_remote" in links and "-s GLOBAL_POSITION_INT -r 10" in links
    with pytest.raises(SitlError, match="numbered 0-9"):
        px4_instances(build / "px4", 1, tmp_path, GeoOrigin(), indices=[10])


def test_taken_ports_are_found_before_anything_starts(tmp_path):
    first = first_free_ardupilot_index(2, json_backend=True, first=20)
    i = first + 1
    taken = socket.create_server(("127.0.0.1", 5762 + 10 * i))  # a listener on loopback only
    try:
        assert ports_in_use(ardupilot_ports(i, False)) == [("tcp", 5762 + 10 * i)]
        assert first_free_ardupilot_index(2, True, first) > i  # the block skips the taken instance
        exe = fake_binary(tmp_path / "bin", "open('started', 'w')\n")
        insts = ardupilot_instances(exe, 2, tmp_path / "w", GeoOrigin(), first_index=first)
        launcher = Launcher(insts)
        with pytest.raises(SitlError, match=f"SITL instance {i}: port TCP {5762 + 10 * i} already in use"):
            launcher.start()
        assert launcher.procs == [] and not any((x.workdir / "started").exists() for x in insts)
    finally:
        taken.close()


def wait_for(cond, timeout_s: float = 20.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not cond():
        time.sleep(0.05)
    return cond()


def test_launcher_stays_parent_stops_children_and_removes_leftovers(tmp_path):
    # stand-in for a SITL binary: records its argv and cwd, then sleeps until stopped
    exe = fake_binary(
        tmp_path / "bin",
        "import json, os, sys, time\n"
        "open('args.json', 'w').write(json.dumps({'argv': sys.argv[1:], 'cwd': os.getcwd()}))\n"
        "time.sleep(60)\n",
    )
    first = first_free_ardupilot_index(2, json_backend=False, first=20)
    insts = ardupilot_instances(
        find_binary("ardupilot", str(exe)), 2, tmp_path / "work", GeoOrigin(), None, first
    )
    leftover = tmp_path / f"lock-{first}"
    leftover.write_text("")
    insts[0].leftovers.append(leftover)
    launcher = Launcher(insts)
    launcher.start()
    try:
        assert wait_for(lambda: all((i.workdir / "args.json").exists() for i in insts))
        for inst in insts:
            rec = json.loads((inst.workdir / "args.json").read_text())
            assert rec["cwd"] == str(inst.workdir)
            assert rec["argv"][:2] == ["-I", str(inst.index)]
        assert launcher.alive() == [True, True] and launcher.problem() is None
        assert leftover.exists()  # kept while the instance runs
    finally:
        launcher.stop(timeout_s=5)
    assert launcher.alive() == [False, False]
    assert all(os.path.exists(i.workdir / "sitl.log") for i in insts)
    assert not leftover.exists()


def test_an_instance_that_dies_is_named_and_a_bind_failure_is_a_taken_port(tmp_path):
    exe = fake_binary(
        tmp_path / "bin",
        "import sys\n"
        "i = int(sys.argv[sys.argv.index('-I') + 1])\n"
        "if i % 2: print(f'bind failed on port {5760 + 10 * i} - Address already in use'); sys.exit(1)\n"
        "print('Segmentation fault'); sys.exit(139)\n",
    )
    first = first_free_ardupilot_index(2, json_backend=False, first=20)
    first += first % 2  # even first: instance first dies, first + 1 has a taken port
    insts = ardupilot_instances(exe, 2, tmp_path / "w", GeoOrigin(), None, first)
    for inst in insts:
        inst.ports = []  # as if the port was taken between the check and the start
    launcher = Launcher(insts)
    launcher.start()
    try:
        assert wait_for(lambda: not any(launcher.alive()))
        problem = launcher.problem()
        assert problem.startswith(f"SITL instance {first} (pid {launcher.procs[0].pid}) exited with code 139")
        assert "Segmentation fault" in problem
        launcher.procs.reverse(), launcher.instances.reverse()
        assert launcher.problem() == (
            f"SITL instance {first + 1}: a port is taken (bind failed on port {5770 + 10 * first} - "
            "Address already in use); choose other instance numbers"
        )
    finally:
        launcher.stop(timeout_s=5)


PARENT = """
import sys, time
from pathlib import Path
from sim_bridge.processes import spawn_child
# the child starts a grandchild in its group, as PX4 starts its startup script and clients
code = "import subprocess, sys, time; g = subprocess.Popen(['sleep', '120']); print(g.pid, flush=True); time.sleep(120)"
child = spawn_child([sys.executable, "-c", code], Path(sys.argv[1]), leftovers=[Path(sys.argv[3])])
deadline = time.monotonic() + 30
while not Path(sys.argv[1]).read_text().strip() and time.monotonic() < deadline:
    time.sleep(0.05)  # until the grandchild runs
print(child.pid, flush=True)
if sys.argv[2] == "raise":
    raise RuntimeError("an uncaught exception in the parent")
time.sleep(120)
"""


@pytest.mark.parametrize("how", ["SIGKILL", "raise"])
def test_a_child_never_outlives_its_parent(tmp_path, how):
    """The parent-death signal and the reaper: a SIGKILLed parent (no chance to clean up) or one
    that dies of an exception without stopping its child leaves no process behind, not even
    what the child started, and no file registered as the child's leftover (PX4's /tmp/px4-*)."""
    import subprocess

    import psutil

    leftover = tmp_path / "px4_lock-x"
    leftover.write_text("")
    parent = subprocess.Popen(
        [sys.executable, "-c", PARENT, str(tmp_path / "child.log"), how, str(leftover)],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])},
    )
    try:
        child = psutil.Process(int(parent.stdout.readline()))
        assert child.ppid() == parent.pid and os.getpgid(child.pid) == child.pid  # own group
        log = tmp_path / "child.log"
        assert wait_for(lambda: log.exists() and log.read_text().strip())
        grandchild = psutil.Process(int(log.read_text().split()[0]))
        assert os.getpgid(grandchild.pid) == child.pid
        if how == "SIGKILL":
            parent.kill()
        parent.wait(20)
        for proc in (child, grandchild):
            assert wait_for(lambda p=proc: not p.is_running() or p.status() == psutil.STATUS_ZOMBIE)
        assert wait_for(lambda: not leftover.exists())
    finally:
        if parent.poll() is None:
            parent.kill()


def test_a_relative_work_root_gives_absolute_paths(tmp_path, monkeypatch):
    """SITL runs inside its working directory: a relative --out once made ArduPilot PANIC
    ("Failed to load defaults from ...") and PX4 not start at all (its server is started by a
    path inside its working directory)."""
    exe = fake_binary(tmp_path / "bin", "")
    monkeypatch.chdir(tmp_path)
    (inst,) = ardupilot_instances(exe, 1, Path("out/sitl"), GeoOrigin())
    assert inst.workdir.is_absolute()
    assert all(Path(f).is_absolute() for f in inst.argv[inst.argv.index("--defaults") + 1].split(","))
    (px4,) = px4_instances(exe.with_name("px4"), 1, Path("out/sitl"), GeoOrigin(), indices=[9])
    assert px4.workdir.is_absolute() and Path(px4.argv[0]).is_absolute()  # started by this path


def test_json_backend_poll_is_bounded():
    """A backend whose SITL always has the next packet ready must still return to its caller."""
    backend = JsonBackend(GeoOrigin(), (0.0, 0.0, 0.0), port=0)
    sitl = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for k in range(1, 41):
            sitl.sendto(documented_packet(k, [1000] * 16), ("127.0.0.1", backend.port))
        time.sleep(0.2)
        assert backend.poll(max_datagrams=16) == 16
        assert backend.poll(max_datagrams=16) == 16 and backend.poll() == 8
    finally:
        sitl.close()
        backend.close()


def test_sitl_start_up_is_timed_on_the_vehicle_clock(tmp_path):
    """Lock-step JSON physics on a loaded host ran at 0.16x: 180 wall seconds of start-up were
    29 s of vehicle time, not even the EKF's 42 s. The SITL start-up deadline is vehicle time."""
    import argparse

    from sim_bridge.eval import SITL_STARTUP_TIMEOUT_S, STARTUP_TIMEOUT_WALL_S, HarnessRun
    from uavlds.config import WorldConfig

    class Sitl:  # a SITL source as the harness sees it: its own clock, nothing wrong with it
        paced, time_s = False, 29.0

        def check(self):
            return None

    run = HarnessRun(argparse.Namespace(timeout_s=None), tmp_path, WorldConfig(), tmp_path)
    try:
        slow = Sitl()
        assert run._check(slow, "staging", 29.0, False, 10 * STARTUP_TIMEOUT_WALL_S) is None
        slow.time_s = SITL_STARTUP_TIMEOUT_S + 1
        assert "s of vehicle time" in run._check(slow, "staging", slow.time_s, False, 60.0)
    finally:
        run.children.kill()


def test_decision_stats_tolerate_telemetry_times_off_the_period(tmp_path):
    """PX4's LOCAL_POSITION_NED times fall a few ms off the decision period: tracking is still
    measured (it was NaN), over the real gap between the two decisions; the faults flightlink
    held through (failed decisions, lost position, refused inputs) are summed."""
    import json

    from sim_bridge.eval import decision_stats

    run = tmp_path / "v0"
    run.mkdir()
    recs = [
        {"kind": "decision", "phase": "running", "t_s": t, "pos_enu": [x, 0, 1], "vel_enu": [1.0, 0, 0]}
        for t, x in [(0.0, 0.0), (0.504, 0.504), (1.0, 1.0), (1.3, 2.0)]  # the last gap is no period
    ]
    recs.append(
        {
            "kind": "summary",
            "decisions": {"decisions": 4, "decision_error": 2, "position_lost": 1},
            "zenoh": {"state_ok": 50, "state_implausible": 3, "world_malformed": 1},
            "link": {"messages": 900, "implausible_position": 2},
            "latency_ms": {"p99": 3.0},
        }
    )
    (run / "decisions.jsonl").write_text("\n".join(json.dumps(r) for r in recs))
    stats = decision_stats(tmp_path, 0.5)
    assert stats["decisions"] == 4 and stats["latency_p99_ms"] == 3.0
    assert (stats["decision_errors"], stats["position_lost"], stats["inputs_dropped"]) == (2, 1, 6)
    assert stats["tracking_err_u_per_s"] == pytest.approx(0.0, abs=1e-9)  # achieved 1 u/s both times


def test_the_harness_gives_flightlink_the_airframes_braking_model(tmp_path):
    """flightlink brakes on real ArduCopter's measured response by default; the harness flies the
    quicker JSBSim emulation with the emulation's model, unless the user's fleet file sets one."""
    from flightlink.config import SafetyConfig, load_fleet_config
    from sim_bridge.eval import write_flightlink_config

    def braking(airframe, user=None, overrides=None):
        s = load_fleet_config(write_flightlink_config(user, tmp_path, airframe), 0, overrides or {}).safety
        return s.reaction_s, s.brake_accel_u_per_s2, s.reaction_z_s, s.brake_accel_z_u_per_s2

    quick = (0.25, 2.0, 0.25, 2.0)
    d = SafetyConfig()
    assert braking("jsbsim") == quick
    assert braking("ardupilot") == braking("ardupilot-json") == (0.65, 1.6, 0.2, 0.5)
    assert (d.reaction_s, d.brake_accel_u_per_s2, d.reaction_z_s, d.brake_accel_z_u_per_s2) == (
        0.65,
        1.6,
        0.2,
        0.5,
    )
    px4 = braking("px4", overrides={"link": {"autopilot": "px4"}})  # as flightlink --autopilot px4
    assert px4 == (0.6, 0.9, 0.35, 2.0)  # PX4's measured stops
    user = tmp_path / "mine.yaml"
    user.write_text("safety: {reaction_s: 0.4}\n")
    assert braking("jsbsim", user)[:2] == (0.4, 2.0)
