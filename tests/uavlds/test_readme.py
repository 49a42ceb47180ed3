"""The README's shell commands: every one is either run here (with a small budget where it has
one) or skipped with the reason, so the README cannot drift from the code unnoticed.

A command added to or changed in the README fails :func:`test_every_readme_command_is_run_or_skipped`
until it is listed in :data:`RUN` or :data:`SKIP`. A block with a compound statement (``for``,
``while``, ``if``) is one script, listed by its whole text.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"

RUN: dict[str, str] = {
    "uavlds eval --policy heuristic --policy random --episodes 20": (
        "uavlds eval --policy heuristic --policy random --episodes 2"
    ),
    "uavlds render --policy heuristic --out episode.png": "uavlds render --policy heuristic --out episode.png",
    "uavlds config show --world": "uavlds config show --world",
    "uavlds bundle verify bundles/quick && uavlds bundle info bundles/quick": (
        "uavlds bundle verify bundles/default && uavlds bundle info bundles/default"
    ),
}
"""README command -> what runs (the same with a smaller budget, or the shipped bundle for the
one the training commands would make)."""

TRAINS = "trains for minutes to hours (tests/learn cover the trainer with tiny budgets)"
NEEDS_RUN = "needs the run trained above (tests/learn and tests/policy_export cover it on tiny runs)"
BENCH = "a benchmark: minutes of CPU (the bench modules have their own tests)"
SITL = "needs an ArduPilot or PX4 SITL build (tests/e2e and tests/sim_bridge fly ../shared/sitl)"
SERVES = "serves until Ctrl-C on fixed ports (tests/sim_bridge/test_cli.py runs it on free ports)"
SKIP: dict[str, str] = {
    "make demo": "builds the virtual environment (tests/e2e/test_demo.py runs the demo itself)",
    "make test": "the whole suite, this test included",
    "make test JOBS=1": "the whole suite, this test included",
    "make test-torch-free": "the torch-free suite on Python 3.13, this test included (CI runs it)",
    ".venv/bin/pytest tests/uavlds": "the uavlds tests, this file among them",
    "make bench": BENCH,
    "uavlds bench env --json": BENCH,
    "uavlds train --algo maac --config configs/quick.yaml --seed 0 --out runs/quick_s0": TRAINS,
    "uavlds train --algo maac --config configs/small-fast.yaml --seed 0 --steps 300000 --out runs/small_s0 --threads 2": TRAINS,
    "uavlds train --algo maac --config configs/paper.yaml --seed 0 --out runs/maac_s0 --threads 1": TRAINS,
    "uavlds train --algo maac --config configs/paper-tuned.yaml --seed 0 --out runs/tuned_s0 --threads 1": TRAINS,
    "uavlds train --algo imahac --config configs/imahac-tuned.yaml --seed 0 --out runs/imahac_tuned_s0 --threads 1": TRAINS,
    "uavlds train --resume --out runs/maac_s0": NEEDS_RUN,
    "uavlds train --algo imahac --config configs/imahac-paper.yaml --seed 0 --out runs/imahac_paper_s0": TRAINS,
    "uavlds plot runs/quick_s0 runs/maac_s0 --out curves.png": NEEDS_RUN,
    "uavlds plot runs/quick_s0 --source eval_sampled --out sampled.png": NEEDS_RUN,
    "uavlds plot runs/quick_s0 --source losses --per-run --out losses.png": NEEDS_RUN,
    "uavlds eval --checkpoint runs/quick_s0": NEEDS_RUN,
    "uavlds eval --checkpoint runs/quick_s0 --sample": NEEDS_RUN,
    "uavlds eval --checkpoint runs/quick_s0/best.pt --sample --seed 2000000": NEEDS_RUN,
    "uavlds compare --config results/six-algorithms-800k/config.yaml --seeds 3 --budget 800000 --sample --out reports/six": TRAINS,
    "uavlds compare --ablation --seeds 3 --budget 200000 --out reports/ablation --sample": TRAINS,
    "uavlds export --checkpoint runs/quick_s0 --out bundles/quick": NEEDS_RUN,
    "uavlds export --checkpoint runs/quick_s0 --out bundles/quick_s --sample": NEEDS_RUN,
    "uavlds export --checkpoint runs/quick_s0 --out bundles/quick_k --sign-key fleet.key": NEEDS_RUN,
    "uavlds bench learn --algo imahac --json && uavlds bench policy --json": BENCH,
    "sim-bridge eval --bundle bundles/default --episodes 5 --out reports/my-eval": (
        "minutes of flight (tests/e2e/test_harness.py flies sim-bridge eval end to end)"
    ),
    "sim-bridge vehicles --n 5 --speedup 10": SERVES,
    "mavproxy.py --master tcp:127.0.0.1:5760": "interactive (tests/sim_bridge/test_mavproxy.py drives MAVProxy)",
    "sim-bridge world --source fleet --n 5 --speedup 10 --fleet sim --zenoh-listen tcp/127.0.0.1:7447": SERVES,
    "sim-bridge sitl --autopilot ardupilot --binary ardupilot/build/sitl/bin/arducopter --n 5 --speedup 5": SITL,
    "sim-bridge eval --bundle bundles/default --airframe ardupilot --binary ardupilot/build/sitl/bin/arducopter "
    "--episodes 3 --speedup 10 --out out/ap": SITL,
    "sim-bridge eval --bundle bundles/default --airframe px4 --binary PX4-Autopilot/build/px4_sitl_default/bin/px4 "
    "--episodes 3 --speedup 2 --out out/px4": SITL,
    "sim-bridge eval ... --episodes 10 --resume --stop-after 3": (
        "an elided command: a study in parts (tests/e2e/test_harness.py flies one in two parts and resumes it)"
    ),
    "sim-bridge bench --json": BENCH,
}
"""README command -> why it does not run here."""

FLY_IT_REASON = (
    "fixed ports (5760-5780, 7447-7452) and a minute of flight; tests/e2e/test_fly_it.py flies "
    "the same recipe on free ports (sim-bridge world for fewer vehicles than the bundle, "
    "flightlink, flightlink replay)"
)


def _strip_comment(line: str) -> str:
    return re.split(r"\s+#(?=\s|$)", line, maxsplit=1)[0].strip()


def readme_commands() -> list[str]:
    """Every command of the README's ``bash`` blocks (continuations joined, comments dropped)."""
    commands = []
    for block in re.findall(r"^```bash\n(.*?)^```", README.read_text(), re.S | re.M):
        if re.search(r"^\s*(for|while|if)\b", block, re.M):
            commands.append(block.strip())
            continue
        for line in block.replace("\\\n", " ").splitlines():
            if line.lstrip().startswith("#"):
                continue
            command = " ".join(_strip_comment(line).split())
            if command:
                commands.append(command)
    return commands


def _is_fly_it(command: str) -> bool:
    return "\n" in command and "flightlink run" in command


def test_every_readme_command_is_run_or_skipped() -> None:
    commands = readme_commands()
    assert len(commands) > 20, "the README's bash blocks were not found"
    unlisted = [c for c in commands if c not in RUN and c not in SKIP and not _is_fly_it(c)]
    assert not unlisted, f"README commands neither run nor skipped here (add them to RUN or SKIP): {unlisted}"
    stale = [c for c in (*RUN, *SKIP) if c not in commands]
    assert not stale, f"listed commands no longer in the README: {stale}"
    assert sum(map(_is_fly_it, commands)) == 1, "the fly-it recipe block is missing"


@pytest.mark.parametrize("command", readme_commands(), ids=lambda c: c.splitlines()[0][:60])
def test_readme_command(command: str, tmp_path: Path) -> None:
    if _is_fly_it(command):
        pytest.skip(FLY_IT_REASON)
    if command in SKIP:
        pytest.skip(SKIP[command])
    for name in ("bundles", "configs"):  # what the commands read; what they write goes to tmp_path
        (tmp_path / name).symlink_to(ROOT / name)
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))
    proc = subprocess.run(
        ["bash", "-c", RUN[command]], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=280
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr
