"""The contributions' instrumentation per run, from the committed ``losses.csv`` files.

Usage (from the repository root): ``.venv/bin/python results/imahac-contributions-small-world/instrumentation.py``
writes ``instrumentation.md`` beside this file. Runs: the finished ones (``compare/kept/``,
which ``uavlds compare`` fills) and the snapshots of unfinished ones (``progress/``, copied
from ``compare/runs/`` by hand while they train; a run in both is read from ``kept/``).
Per run, over its logged update rounds in two windows, the whole run and its last quarter
of env steps: the mean share of dissimilarity pairs with a non-zero weight (eq. 2), the
means of the TT-PER time factor's min / median / max over the buffer (eq. 4's 1 - e^{-K T}),
and the mean head-dissimilarity term (1 - mean cosine between the attention heads' outputs,
l.143). "-": not logged (the switch is off).
"""

import csv
import math
from pathlib import Path

HERE = Path(__file__).resolve().parent
SOURCES = ((HERE / "compare" / "kept", "finished"), (HERE / "progress", "unfinished"))
COLUMNS = (
    ("dissim_active_fraction", "dissim. pairs active"),
    ("tt_per_factor_min", "TT-PER factor min"),
    ("tt_per_factor_median", "median"),
    ("tt_per_factor_max", "max"),
    ("head_dissim", "head dissim."),
)


def _mean(rows: list[dict[str, str]], key: str) -> float:
    values = [float(r[key]) for r in rows if r.get(key) not in (None, "")]
    return sum(values) / len(values) if values else math.nan


def table() -> str:
    """One Markdown row per run and window."""
    head = ["run", "status", "env steps logged", "window", *(name for _, name in COLUMNS)]
    lines = ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    seen = set()
    for folder, status in SOURCES:
        for path in sorted(folder.glob("*/losses.csv")):
            if path.parent.name in seen:
                continue
            seen.add(path.parent.name)
            with open(path) as f:
                rows = list(csv.DictReader(f))
            if not rows:
                continue
            last = int(rows[-1]["env_step"])
            quarter = [r for r in rows if int(r["env_step"]) >= 0.75 * last]
            for window, part in (("all", rows), ("last 25 %", quarter)):
                shown = ["-" if math.isnan(v) else f"{v:.3f}" for v in (_mean(part, k) for k, _ in COLUMNS)]
                lines.append(
                    f"| {path.parent.name} | {status} | {last:,} | {window} | " + " | ".join(shown) + " |"
                )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    (HERE / "instrumentation.md").write_text(table())
    print(table(), end="")
