"""The contributions' instrumentation per run, from the committed ``compare/kept/*/losses.csv``.

Usage (from the repository root): ``.venv/bin/python results/imahac-contributions-small-world/instrumentation.py``
writes ``instrumentation.md`` beside this file. Per run, over its update rounds (one
``losses.csv`` row per logged round) in two windows, the whole run and its last quarter of env
steps: the mean share of dissimilarity pairs with a non-zero weight (eq. 2), the means of the
TT-PER time factor's min / median / max over the buffer (eq. 4's 1 - e^{-K T}), and the mean
head-dissimilarity term (1 - mean cosine between the attention heads' outputs, l.143).
"""

import csv
import math
from pathlib import Path

HERE = Path(__file__).resolve().parent
KEPT = HERE / "compare" / "kept"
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
    """One Markdown row per kept run and window (NaN, shown as "-": not logged, the switch is off)."""
    head = ["run", "env steps", "window", *(name for _, name in COLUMNS)]
    lines = ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    for path in sorted(KEPT.glob("*/losses.csv")):
        with open(path) as f:
            rows = list(csv.DictReader(f))
        if not rows:
            continue
        last = int(rows[-1]["env_step"])
        for window, part in (
            ("all", rows),
            ("last 25 %", [r for r in rows if int(r["env_step"]) >= 0.75 * last]),
        ):
            cells = [_mean(part, key) for key, _ in COLUMNS]
            shown = ["-" if math.isnan(v) else f"{v:.3f}" for v in cells]
            lines.append(f"| {path.parent.name} | {last:,} | {window} | " + " | ".join(shown) + " |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    (HERE / "instrumentation.md").write_text(table())
    print(table(), end="")
