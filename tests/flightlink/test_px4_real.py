"""flightlink and ``sim-bridge eval`` flying real PX4 v1.15 SITL (the SIH quadrotor, lock-step at 4x).

PX4 comes from ``../shared/sitl/px4`` next to the repository (``UAVLDS_SITL_DIR`` names another
``sitl`` folder); without it these tests skip. The eval test starts its own two instances; the
flight tests share one instance (EKF2 needs about 36 s of vehicle time before PX4's arming
checks pass). :class:`Px4View`, on PX4's GCS link (UDP 18570 + i), reads what PX4 itself
reports: HEARTBEAT mode and armed flag, LOCAL_POSITION_NED, POSITION_TARGET_LOCAL_NED, parameters.
Instance numbers start at 5 and skip any whose lock file exists or whose ports are taken.
"""

from __future__ import annotations

import contextlib
import glob
import json
import math
import os
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
from flhelpers import StandInWorld, wait_for
from sitl_helpers import PX4_BIN, Watched, needs_px4, sitl

from uavlds.geodesy import GeoOrigin

pytestmark = [pytest.mark.slow, needs_px4, sitl]
SPEED = 4.0
"""PX4_SIM_SPEED_FACTOR: vehicle seconds per wall second (lock-step)."""
OFFBOARD = 6 << 16
LOITER = (4 << 16) | (3 << 24)
BIN = Path(sys.executable).parent


class Px4View:
    """PX4's GCS link, read on a thread; PX4 streams to whoever last wrote, so we send a HEARTBEAT
    and ask for LOCAL_POSITION_NED and POSITION_TARGET_LOCAL_NED at 10 Hz."""

    def __init__(self, index: int) -> None:
        os.environ["MAVLINK20"] = "1"
        from pymavlink import mavutil

        self.conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{18570 + index}", source_system=240, source_component=190
        )
        self.hb = self.lp = self.pt = None
        self.t_ms = 0
        self.modes: list[tuple[int, int, bool]] = []
        """(time_boot_ms, custom_mode, armed) at each change."""
        self.params: dict[str, float] = {}
        self.wanted: set[str] = set()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        next_hello = 0.0
        while not self._stop.is_set():
            if time.monotonic() >= next_hello:
                next_hello = time.monotonic() + 0.5
                self.conn.mav.heartbeat_send(6, 8, 0, 0, 0)  # a GCS
                for name in list(self.wanted - set(self.params)):
                    self.conn.mav.param_request_read_send(self.conn.target_system, 1, name.encode(), -1)
                for msg_id, seen in ((32, self.lp), (85, self.pt)):  # until PX4 has taken the request
                    if seen is None and self.conn.target_system:
                        self.conn.mav.command_long_send(
                            self.conn.target_system, 1, 511, 0, msg_id, 1e5, 0, 0, 0, 0, 0
                        )
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            if msg is None or msg.get_srcComponent() != 1:
                continue
            kind = msg.get_type()
            if kind == "HEARTBEAT":
                self.conn.target_system = msg.get_srcSystem()
                state = (msg.custom_mode, bool(msg.base_mode & 128))
                if not self.modes or self.modes[-1][1:] != state:
                    self.modes.append((self.t_ms, *state))
                self.hb = msg
            elif kind == "LOCAL_POSITION_NED":
                self.lp, self.t_ms = msg, msg.time_boot_ms
            elif kind == "POSITION_TARGET_LOCAL_NED":
                self.pt = msg
            elif kind == "PARAM_VALUE":
                value = msg.param_value
                if msg.param_type != 9:  # PX4 sends integers bit for bit in the float
                    value = struct.unpack("<i", struct.pack("<f", value))[0]
                self.params[msg.param_id] = value

    def param(self, name: str, timeout_s: float = 20.0) -> float | None:
        self.wanted.add(name)
        wait_for(lambda: name in self.params, timeout_s)
        return self.params.get(name)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.conn.close()


def px4_files() -> set[str]:
    return set(glob.glob("/tmp/px4-sock-*") + glob.glob("/tmp/px4_lock-*"))


def processes_under(root: Path) -> list[psutil.Process]:
    """Live processes whose working directory lies under ``root``."""
    out = []
    for p in psutil.process_iter():
        try:
            if p.cwd().startswith(str(root)):
                out.append(p)
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            pass
    return out


def test_eval_flies_two_px4_vehicles_and_leaves_nothing_behind(tmp_path: Path, steer2: Path) -> None:
    """``sim-bridge eval --airframe px4``: two instances, one short episode, everything stopped."""
    before = px4_files()
    short = tmp_path / "short.yaml"
    short.write_text("episode_steps: 20\n")
    out = tmp_path / "eval"
    argv = [str(BIN / "sim-bridge"), "eval", "--bundle", str(steer2), "--airframe", "px4"]
    argv += ["--binary", str(PX4_BIN), "--speedup", f"{SPEED:g}", "--episodes", "1", "--config", str(short)]
    argv += ["--out", str(out), "--timeout-s", "240"]
    run = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["problems"] == []
    assert metrics["results"]["px4"]["episodes"] == 1
    assert metrics["per_episode"]["px4"]["episode_steps"] == [20.0]
    logs = sorted((out / "logs").glob("*/decisions.jsonl"))
    assert len(logs) == 2
    for log in logs:
        recs = [json.loads(line) for line in log.read_text().splitlines()]
        assert any(r.get("what") == "airborne" for r in recs)
        assert any(r.get("what") == "ekf_origin" for r in recs)  # the harness passed --world-origin
        assert sum(r.get("phase") == "running" for r in recs) >= 15  # 20 steps, both vehicles decided
    assert processes_under(out) == []
    assert px4_files() == before  # /tmp/px4-sock-i and /tmp/px4_lock-i removed
    assert not list(out.rglob("*.ulg"))  # SDLOG_MODE -1: no PX4 flight log


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL], ids=lambda s: s.name)
def test_an_interrupted_or_killed_px4_eval_leaves_nothing_behind(
    tmp_path: Path, steer2: Path, sig: int
) -> None:
    """SIGINT/SIGTERM: the harness stops its PX4 instances and flightlinks and removes their
    /tmp/px4-* files itself (exit 130); SIGKILL: it cannot, and the parent-death signal and the
    reaper (sim_bridge.processes) do."""
    argv = [str(BIN / "sim-bridge"), "eval", "--bundle", str(steer2), "--airframe", "px4"]
    argv += ["--binary", str(PX4_BIN), "--speedup", f"{SPEED:g}", "--out", str(tmp_path / "eval")]
    w = Watched(argv + ["--timeout-s", "240"])
    try:
        assert w.wait_for(
            lambda: len(w.named("flightlink run")) == 2 and len(w.named("bin/px4 -i")) == 2, 180
        ), w.output
        indices = [p.cmdline()[p.cmdline().index("-i") + 1] for p in w.named("bin/px4 -i")]
        ours = [Path(f"/tmp/{name}-{i}") for i in indices for name in ("px4-sock", "px4_lock")]
        assert w.wait_for(lambda: all(f.exists() for f in ours), 30), ours
        w.proc.send_signal(sig)
        code = w.wait(60)
    finally:
        w.close()
    if sig == signal.SIGKILL:
        assert code == -signal.SIGKILL
    else:
        assert code == 130, w.output
        assert "interrupted" in w.output and "Traceback" not in w.output
    assert w.left_alive() == []
    assert wait_for(lambda: not any(f.exists() for f in ours), 10), [f for f in ours if f.exists()]


@pytest.fixture(scope="module")
def px4(tmp_path_factory: pytest.TempPathFactory):
    """One PX4 instance at 4x and a view of it; stopped, with its /tmp files, at the end."""
    from sim_bridge.sitl import Launcher, free_px4_indices, px4_instances

    (index,) = free_px4_indices(1, first=5)
    workroot = tmp_path_factory.mktemp("px4")
    (inst,) = px4_instances(PX4_BIN.resolve(), 1, workroot, GeoOrigin(), SPEED, [index])
    launcher = Launcher([inst])
    launcher.start()
    view = Px4View(index)
    try:
        yield inst, view
    finally:
        view.close()
        launcher.stop()
    assert not any(launcher.alive()) and processes_under(workroot) == []
    assert not any(p.exists() for p in inst.leftovers), inst.leftovers


def test_a_refusal_names_px4s_statustext(px4) -> None:
    """Arming before EKF2 has settled (the first use of the instance: 36 s of vehicle time, 9 s of
    wall time at 4x) is refused; the error carries PX4's whole STATUSTEXT (PX4 sends it only to a
    link that heard a GCS HEARTBEAT, and a text over 50 bytes in chunks)."""
    from flightlink import mavlink_session as ms
    from flightlink.config import LinkConfig
    from flightlink.errors import CommandDenied

    inst, _ = px4
    link = ms.connect(LinkConfig(connect=inst.mavlink, autopilot="px4", command_retries=2))
    heartbeat = None
    try:
        ms.wait_heartbeat(link, 60)
        heartbeat = ms.HeartbeatSender(link).start()
        ms.drain(link, 1.0)  # PX4 hears our HEARTBEAT: STATUSTEXT from now on
        with pytest.raises(CommandDenied) as refused:
            ms.arm(link, timeout_s=1.0)  # arm() retries until its deadline: 1 s, long before EKF2 settles
        assert not link.telemetry.prearm_ok  # PX4's own pre-arm bit agrees
        assert refused.value.command == "MAV_CMD_COMPONENT_ARM_DISARM"
        assert refused.value.result == "MAV_RESULT_TEMPORARILY_REJECTED for 1 s"
        assert refused.value.statustext == "Arming denied: Resolve system health failures first"
    finally:
        if heartbeat is not None:
            heartbeat.stop()
        link.close()


def test_parameters_take_effect(px4) -> None:
    """What px4-rc.params sets is what PX4 reports (PX4 v1.15 ignores PX4_PARAM_* variables)."""
    inst, view = px4
    origin = GeoOrigin()
    expected = {
        "MAV_SYS_ID": inst.index + 1,
        "COM_RC_IN_MODE": 4,
        "COM_RCL_EXCEPT": 4,
        "NAV_RCL_ACT": 0,
        "NAV_DLL_ACT": 0,
        "COM_OBL_RC_ACT": 5,
        "COM_OF_LOSS_T": SPEED,  # 1 s of wall time
        "SIH_LOC_LAT0": round(origin.lat_deg * 1e7),
        "SIH_LOC_H0": origin.alt_m,
    }
    got = {name: view.param(name) for name in expected}
    assert got == pytest.approx(expected)


def test_the_ekf_origin_places_px4s_local_frame_in_the_world(px4) -> None:
    """PX4 sets its EKF origin from SIH's noisy GPS at boot, decimetres to metres from the SIH home
    (the world origin; 0.4-1.5 m in the boots measured, reports/fidelity/px4_origin.py): LOCAL_POSITION_NED taken
    as relative to the world origin is off the truth (GLOBAL_POSITION_INT through the world
    origin, as the world server judges) by that much; placed by GPS_GLOBAL_ORIGIN
    (``world_origin_geo``) it agrees within 0.1 u."""
    from flightlink import mavlink_session as ms
    from flightlink.config import FlightlinkConfig, LinkConfig
    from flightlink.frames import Frames, NedM
    from flightlink.loop import place_origin

    inst, _ = px4
    world, unit_m = GeoOrigin(), 2.0
    cfg = FlightlinkConfig(
        link=LinkConfig(connect=inst.mavlink, autopilot="px4"),
        world_origin_geo=(world.lat_deg, world.lon_deg, world.alt_m),
    )
    link = ms.connect(cfg.link)
    pairs: list[tuple[object, object]] = []

    def pair(msg, _wall) -> None:  # GLOBAL_POSITION_INT and the LOCAL_POSITION_NED of its moment (landed)
        lp = link.telemetry.local_position
        if (
            msg.get_type() == "GLOBAL_POSITION_INT"
            and lp is not None
            and abs(lp.time_boot_ms - msg.time_boot_ms) < 300
        ):
            pairs.append((lp, msg))

    link.listeners.append(pair)
    heartbeat = None
    try:
        ms.wait_heartbeat(link, 60)
        heartbeat = ms.HeartbeatSender(link).start()
        ms.request_telemetry(link, 10.0)
        ms.command(
            link,
            ms.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
            (ms.mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 1e5),
        )
        ms.wait_ready(link, 120)
        placed = Frames(unit_m, place_origin(cfg, ms.wait_ekf_origin(link, 10), unit_m))
        pairs.clear()
        ms.wait_vehicle_s(link, 3.0)
    finally:
        if heartbeat is not None:
            heartbeat.stop()
        link.close()
    assert len(pairs) >= 10, len(pairs)
    assumed = Frames(unit_m)  # LOCAL_NED zero taken to be the world origin
    errors = {"assumed": [], "placed": []}
    for lp, gp in pairs:
        n, e, d = world.to_ned(gp.lat * 1e-7, gp.lon * 1e-7, gp.alt * 1e-3)
        truth = (e / unit_m, n / unit_m, -d / unit_m)
        for name, frames in (("assumed", assumed), ("placed", placed)):
            p = frames.pos_to_enu(NedM(lp.x, lp.y, lp.z))
            errors[name].append(math.dist((p.x_u, p.y_u, p.z_u), truth))
    worst = {name: max(v) for name, v in errors.items()}
    print(f"LOCAL_POSITION_NED vs the world's truth, worst of {len(pairs)} (u): {worst}")
    shift_u = math.dist(placed.origin_enu_u, (0.0, 0.0, 0.0))  # fixed at this boot: 0.19-0.76 u seen
    assert worst["placed"] < 0.1, worst
    assert min(errors["assumed"]) > worst["placed"], worst
    assert abs(float(np.median(errors["assumed"])) - shift_u) < 0.03, (errors, shift_u)  # all of the gap


class FlightlinkRun:
    """One ``flightlink run`` against the PX4 instance, its console output in a file."""

    def __init__(self, bundle: Path, url: str, world: StandInWorld, log_dir: Path, args: tuple = ()) -> None:
        log_dir.mkdir(parents=True)
        self.log_dir = log_dir
        argv = [
            str(BIN / "flightlink"),
            "run",
            "--bundle",
            str(bundle),
            "--connect",
            url,
            "--autopilot",
            "px4",
        ]
        argv += ["--vehicle", "0", "--fleet", world.fleet, "--log-dir", str(log_dir), "--on-exit", "hold"]
        argv += world.zenoh_args(0) + list(args)
        with open(log_dir / "console.txt", "w") as console:
            self.proc = subprocess.Popen(
                argv, stdout=console, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL
            )

    def records(self) -> list[dict]:
        out = []
        for path in self.log_dir.glob("*/decisions.jsonl"):
            for line in path.read_text().splitlines():
                with contextlib.suppress(json.JSONDecodeError):  # a line being written
                    out.append(json.loads(line))
        return out

    def decisions(self, phase: str) -> list[dict]:
        return [r for r in self.records() if r.get("kind") == "decision" and r["phase"] == phase]

    def console(self) -> str:
        return (self.log_dir / "console.txt").read_text()[-3000:]

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)


def test_flightlink_flies_px4_and_px4_holds_when_the_stream_stops(px4, steer2: Path, tmp_path: Path) -> None:
    """The whole checklist on real PX4, which a ground station left disarmed in OFFBOARD (its
    checks never pass there: flightlink switches it to AUTO.LOITER first); position and velocity
    setpoints as PX4 echoes them; SIGTERM holds (AUTO.LOITER); a second flightlink takes the
    airborne vehicle back into OFFBOARD; killed, PX4's offboard-loss failsafe holds after
    COM_OF_LOSS_T of vehicle time."""
    inst, view = px4
    world = StandInWorld("px4real", 2)
    world.spawn = {0: (-2.0, -1.0, 2.5)}  # ENU u; unit_m 2: NED (-2, -4, -5) m
    spawn_ned = (-2.0, -4.0, -5.0)
    speed_mps = 2.0  # the world's 1 u/s
    runs = []
    try:
        wait_for(lambda: view.hb is not None, 30)
        view.conn.mav.command_long_send(view.conn.target_system, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)  # OFFBOARD
        assert wait_for(lambda: view.hb.custom_mode == OFFBOARD, 30), view.modes
        first = FlightlinkRun(steer2, inst.mavlink, world, tmp_path / "first")
        runs.append(first)

        def at_spawn() -> bool:
            pt, lp = view.pt, view.lp
            return (
                pt is not None
                and lp is not None
                and math.dist((pt.x, pt.y, pt.z), spawn_ned) < 0.05
                and math.dist((lp.x, lp.y, lp.z), spawn_ned) < 1.0
            )

        assert wait_for(at_spawn, 180), (view.pt, view.lp, view.modes, first.console())
        armed_modes = [mode for _, mode, armed in view.modes if armed]
        assert armed_modes[0] == OFFBOARD, view.modes  # OFFBOARD accepted (setpoints first), then armed
        disarmed = [mode for _, mode, armed in view.modes if not armed]
        assert disarmed[disarmed.index(OFFBOARD) :][:2] == [OFFBOARD, LOITER], view.modes
        assert any(r.get("what") == "airborne" for r in first.records())

        world.hubs = ((1.0, 0.0, 0.0), (0.0, 0.0, 0.0))  # the steering policy: action 1, east
        world.phase = "running"  # velocity setpoints
        assert wait_for(lambda: len(first.decisions("running")) >= 8, 60), first.console()
        pt, lp = view.pt, view.lp
        assert all(r["setpoint"]["type_mask"] == 3527 for r in first.decisions("running"))
        assert pt.type_mask & 0b111 == 0b111, pt.type_mask  # PX4's target: position ignored
        assert math.dist((pt.vx, pt.vy, pt.vz), (0.0, speed_mps, 0.0)) < 1e-3, pt
        assert lp.vy > 0.6 * speed_mps and abs(lp.vx) < 0.3 * speed_mps, lp  # PX4 follows it

        first.proc.send_signal(signal.SIGTERM)
        assert first.proc.wait(30) == 0, first.console()
        assert view.hb.custom_mode == LOITER and view.hb.base_mode & 128, view.modes  # held, still armed
        assert view.lp.z < -3.0

        world.hubs = ((2.0, 0.0, 0.0), (0.0, 0.0, 0.0))  # action 2: west
        position_mode = ("--setpoint-mode", "position")
        second = FlightlinkRun(steer2, inst.mavlink, world, tmp_path / "second", position_mode)
        runs.append(second)
        assert wait_for(lambda: len(second.decisions("running")) >= 6, 90), second.console()
        assert view.hb.custom_mode == OFFBOARD
        pt, lp = view.pt, view.lp
        sent = [r["setpoint"] for r in second.decisions("running")[-10:]]
        assert all(sp["type_mask"] == 3576 for sp in sent)
        assert pt.type_mask & 0b111000 == 0, pt.type_mask  # PX4's target: a position
        assert any(math.dist((pt.x, pt.y, pt.z), sp["ned"]) < 1e-3 for sp in sent), (pt, sent)
        assert lp.vy < -0.1 * speed_mps, lp.vy  # west, but slowly: PX4 chases a target 1 m ahead (~0.5 m/s)
        second.proc.kill()
        killed_ms = view.t_ms
        assert wait_for(lambda: view.modes[-1][0] > killed_ms and view.modes[-1][1] != OFFBOARD, 60)
        changed_ms, mode, armed = view.modes[-1]
        loss_s = (changed_ms - killed_ms) / 1000.0
        print(f"PX4 left OFFBOARD {loss_s:.2f} s (vehicle) after flightlink was killed")
        assert mode == LOITER and armed and view.lp.z < -3.0
        assert SPEED - 0.5 <= loss_s <= SPEED + 3.0  # COM_OF_LOSS_T = 4 s of vehicle time
    finally:
        for r in runs:
            r.close()
        world.close()
