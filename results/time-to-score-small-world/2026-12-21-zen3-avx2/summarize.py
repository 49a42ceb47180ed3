"""One line per time-to-score output file of this folder: reached, env steps, wall and CPU
minutes of training, collection and update minutes, and the share of CPU time the host stole
over the run (from the /proc/stat lines the run scripts write before and after).

Usage: python summarize.py [FILE ...]   (default: every *.txt here)
"""

import json
import sys
from pathlib import Path


def result(path: Path) -> dict:
    """The run's ``--json`` object (its output's last JSON line)."""
    return json.loads([line for line in path.read_text().splitlines() if line.startswith("{")][-1])


def summary(path: Path) -> str:
    lines = path.read_text().splitlines()
    stat = [[int(x) for x in line.split()[1:]] for line in lines if line.startswith("cpu  ")]
    delta = [b - a for a, b in zip(stat[0], stat[-1])]
    steal = 100.0 * delta[7] / sum(delta)
    r = result(path)
    return (
        f"| {path.name} | {'yes' if r['reached'] else 'no'} | {r['env_steps'] // 1000}k | "
        f"{r['train_minutes']:.2f} | {r['train_cpu_minutes']:.2f} | {r['collect_minutes']:.2f} | "
        f"{r['update_minutes']:.2f} | {steal:.1f} % |"
    )


if __name__ == "__main__":
    here = Path(__file__).parent
    files = [Path(f) for f in sys.argv[1:]] or sorted(here.glob("*.txt"))
    print("| file | reached | env steps | wall min | CPU min | collect min | update min | host steal |")
    print("|---|---|---|---|---|---|---|---|")
    for f in files:
        print(summary(f))
