"""``sim-bridge eval`` on real ArduCopter SITL (``../shared/sitl/ardupilot``; skipped, saying so,
without it): two vehicles of ArduPilot's own quad model fly an episode of the scripted ferry's
world with the world server's cargo rules, and no process is left behind when the harness is
interrupted (SIGINT, SIGTERM) or killed (SIGKILL).

ArduPilot instance numbers start at 20 with all their ports free (other tests on this machine
use the low ones).
"""

from __future__ import annotations

import json
import math
import signal
from pathlib import Path

import pytest
from sitl_helpers import ARDUPILOT, Watched, bin_path, free_instance, needs_ardupilot, sitl

pytestmark = [needs_ardupilot, pytest.mark.slow, sitl]


def test_two_ardupilot_vehicles_fly_an_eval_episode_with_the_cargo_rules(
    tmp_path: Path, ferry_bundle: Path
) -> None:
    out = tmp_path / "report"
    short = tmp_path / "short.yaml"
    short.write_text("episode_steps: 120\n")  # 60 s: enough for the ferry's pick-up
    i = free_instance(2)
    w = Watched(
        [bin_path("sim-bridge"), "eval", "--bundle", str(ferry_bundle), "--airframe", "ardupilot"]
        + ["--binary", str(ARDUPILOT / "arducopter"), "--sitl-instance", str(i), "--speedup", "20"]
        + ["--config", str(short), "--out", str(out), "--timeout-s", "400"]
    )
    try:
        assert w.wait_line("episode 0: running", 300), w.output
        assert len(w.named("arducopter")) == 2 and len(w.named("flightlink run")) == 2
        code = w.wait(300)
    finally:
        w.close()
    assert code == 0, w.output
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["problems"] == []
    flown = doc["per_episode"]["ardupilot"]
    assert flown["episode_steps"] == [120.0]
    # the world server's rules ran on the true positions: the ferry's pick-up (reward 20) counted.
    # Travel rewards telescope to a few units at most; contacts cost 10 each (ArduCopter's lag
    # has the ferry touch the ground under its box now and then), so they are added back.
    contacts = sum(flown[k][0] for k in ("building_collisions", "uav_collisions", "boundary_collisions"))
    assert flown["return_sum"][0] + 10 * contacts > 12, w.output
    ((start, end),) = doc["windows_s"]
    assert end - start == pytest.approx(60.0, abs=1.0)  # on the vehicles' clock
    for run in sorted((out / "logs").glob("*-v*-*")):
        kinds = [json.loads(line) for line in (run / "decisions.jsonl").read_text().splitlines()]
        assert {"ekf_origin", "airborne", "exit"} <= {r.get("what") for r in kinds if r["kind"] == "event"}
        (placed,) = [r["origin_enu_u"] for r in kinds if r.get("what") == "ekf_origin"]
        assert math.dist(placed, kinds[0]["config"]["origin_enu_u"]) < 0.1  # SITL's GPS: 0.045 u seen
        assert any(r.get("phase") == "running" for r in kinds if r["kind"] == "decision")
    assert "ardupilot (1 ep)" in (out / "table.txt").read_text()
    assert w.left_alive() == []


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL], ids=lambda s: s.name)
def test_an_interrupted_or_killed_harness_leaves_no_process(
    tmp_path: Path, ferry_bundle: Path, sig: int
) -> None:
    """SIGINT/SIGTERM: the harness stops everything itself (exit 130, no nan figures); SIGKILL:
    it cannot, and the kernel's parent-death signal ends every SITL instance and flightlink."""
    out = tmp_path / "report"
    w = Watched(
        [bin_path("sim-bridge"), "eval", "--bundle", str(ferry_bundle), "--airframe", "ardupilot"]
        + ["--binary", str(ARDUPILOT / "arducopter"), "--sitl-instance", str(free_instance(2))]
        + ["--out", str(out), "--timeout-s", "300"]
    )
    try:
        assert w.wait_for(
            lambda: len(w.named("flightlink run")) == 2 and len(w.named("arducopter")) == 2, 120
        ), w.output
        w.proc.send_signal(sig)
        code = w.wait(60)
    finally:
        w.close()
    if sig == signal.SIGKILL:
        assert code == -signal.SIGKILL
    else:
        assert code == 130, w.output
        assert "interrupted" in w.output and "nan" not in w.output and "Traceback" not in w.output
    assert len(w.pids) >= 4
    assert w.left_alive() == []
