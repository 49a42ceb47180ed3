"""The current answer of results/README.md, re-derived from the committed files.

Usage: .venv/bin/python results/summary.py   (from the repository root; prints a Markdown table)

Each row reads the Scores of its policies from committed `uavlds eval` outputs (the
"Score = N_small + 1.5 N_big" line: mean ± 95 % CI over the evaluation episodes) or a study's
summary.csv, and the env steps and wall-clock of its runs from their train.csv (the last row:
the run's end; the evaluated checkpoint is its last one, at most 50k steps before; wall_s is
the run's training wall-clock, summed over resumes). The mean
over seeds carries a 95 % Student-t interval over the seeds (n - 1 degrees of freedom), which
two seeds make wide (t = 12.7). What the files do not record (the machine) is written here,
as the experiments' READMEs give it.
"""

import csv
import re
import statistics
from dataclasses import dataclass, field
from pathlib import Path

from scipy import stats

ROOT = Path(__file__).resolve().parent.parent
SCORE_LINE = "Score = N_small + 1.5 N_big"
BF16_CPU = "2 shared cores with AVX512-BF16 (model not recorded), 1 thread per run, bf16"
ICE_LAKE = "2 shared cores, Ice Lake without bf16 units, 1 thread per run, fp32"


def eval_scores(path: str) -> dict[str, tuple[float, float]]:
    """Column name -> (Score, its 95 % CI half-width) for every table in a `uavlds eval` output."""
    out: dict[str, tuple[float, float]] = {}
    columns: list[str] = []
    for line in (ROOT / path).read_text().splitlines():
        if line.startswith("metric "):
            columns = re.split(r"\s{2,}", line.strip())[1:]
        elif line.startswith(SCORE_LINE):
            values = re.findall(r"(-?\d+\.\d+)(?: ± (\d+\.\d+))?", line[len(SCORE_LINE) :])
            for name, (mean, ci) in zip(columns, values, strict=True):
                out[name] = (float(mean), float(ci or 0.0))
    return out


def run_end(run: str) -> tuple[int, float]:
    """(env steps, wall-clock hours) at the last row of a run's train.csv."""
    with open(ROOT / run / "train.csv") as f:
        *_, last = csv.DictReader(f)
    return int(last["env_step"]), float(last["wall_s"]) / 3600


@dataclass
class Row:
    algo: str
    world: str
    config: str
    heuristic: float
    scores: list[tuple[float, float]]  # per seed: Score, CI half-width over episodes
    seeds: str
    machine: str
    experiment: str
    runs: list[str] = field(default_factory=list)
    steps: str = ""
    wall: str = ""

    def cells(self) -> list[str]:
        means = [s for s, _ in self.scores]
        mean = statistics.fmean(means)
        if len(means) > 1:
            half = stats.t.ppf(0.975, len(means) - 1) * statistics.stdev(means) / len(means) ** 0.5
            over_seeds = f"{mean:.1f} ± {half:.1f}"
        else:
            over_seeds = f"{mean:.1f}"
        per_seed = ", ".join(f"{s:.1f} ± {c:.1f}" for s, c in self.scores)
        steps, wall = self.steps, self.wall
        if self.runs:
            ends = [run_end(r) for r in self.runs]
            lo_s, hi_s = (f"{e / 1e6:.2f}M" for e in (min(ends)[0], max(ends)[0]))
            steps = lo_s if lo_s == hi_s else f"{lo_s}–{hi_s}"
            lo, hi = min(h for _, h in ends), max(h for _, h in ends)
            wall = f"{lo:.1f} h" if f"{lo:.1f}" == f"{hi:.1f}" else f"{lo:.1f}–{hi:.1f} h"
        return [
            self.algo,
            self.world,
            f"[`{Path(self.config).name}`](../{self.config})",
            f"**{over_seeds}**",
            f"{100 * mean / self.heuristic:.0f} %",
            per_seed,
            self.seeds,
            steps,
            wall,
            self.machine,
            f"[{Path(self.experiment).parent.name if self.experiment.endswith('.md') else self.experiment}]({self.experiment}{'' if self.experiment.endswith('.md') else '/'})",
        ]


def rows() -> list[Row]:
    heuristic = eval_scores("results/paper-schedule/eval_greedy_2h.txt")["heuristic (10 ep)"][0]
    maac = eval_scores("results/imahac-vs-maac-paper-world/eval_sampled_maac.txt")
    is13 = eval_scores("results/is-correction/eval_sampled_s1_s3.txt")
    fp32 = eval_scores("results/is-correction/eval_sampled_fp32_s0_s2.txt")
    no_is = {
        **eval_scores("results/imahac-tuned-readings/eval_sampled.txt"),
        **eval_scores("results/imahac-vs-maac-paper-world/eval_sampled_s2_s3.txt"),
        **eval_scores("results/imahac-vs-maac-paper-world/eval_sampled_s4_s5.txt"),
    }
    paper = eval_scores("results/paper-schedule/eval_sampled_2h.txt")
    small = eval_scores("results/entropy-and-update-ratio/eval_sampled_bundle_default.txt")
    small_heuristic = eval_scores("results/entropy-and-update-ratio/heuristic_ablation_small_worlds.txt")
    with open(ROOT / "reports/ablation-small/per_run.csv") as f:
        ablation = {r["label"]: r for r in csv.DictReader(f)}
    paper_world = "paper (5 UAVs, 3 buildings, 10 + 10 boxes)"
    small_world = "small (5 UAVs, 9 × 9, 1 building, 6 small boxes)"
    col = "checkpoint:{} (sampled) (10 ep)".format
    vs = "results/imahac-vs-maac-paper-world"
    return [
        Row(
            "MAAC",
            paper_world,
            "configs/paper-tuned.yaml",
            heuristic,
            [maac[col(f"p8_maac_s{s}")] for s in (0, 1)],
            "0, 1",
            BF16_CPU,
            "imahac-vs-maac-paper-world",
            runs=[f"{vs}/maac_s{s}" for s in (0, 1)],
        ),
        Row(
            "IMAHAC",
            paper_world,
            "configs/imahac-tuned.yaml",
            heuristic,
            [is13[col(f"p11_is_s{s}")] for s in (1, 3)],
            "1, 3",
            BF16_CPU,
            "is-correction",
            runs=[f"results/is-correction/imahac-tuned_s{s}" for s in (1, 3)],
        ),
        Row(
            "IMAHAC",
            paper_world,
            "configs/imahac-tuned-fp32.yaml",
            heuristic,
            [fp32[col(f"p12_tunedis_s{s}")] for s in (0, 2)],
            "0, 2 (to 1.0M only)",
            ICE_LAKE,
            "is-correction",
            runs=[f"results/is-correction/imahac-tuned-fp32_s{s}" for s in (0, 2)],
        ),
        Row(
            "IMAHAC without the IS correction",
            paper_world,
            f"{vs}/imahac-tuned-no_is.yaml",
            heuristic,
            [no_is[col(n)] for n in ("p7_disown_s0", "p7_disown_s1", "p8_tuned_s2", "p8_tuned_s3")]
            + [no_is[col(n)] for n in ("p9_tuned_s4", "p9_tuned_s5")],
            "0–5",
            BF16_CPU,
            "imahac-vs-maac-paper-world",
            runs=[f"{vs}/imahac-tuned-no_is_s{s}" for s in range(6)],
        ),
        Row(
            "MAAC",
            paper_world + ", Table 2's schedule",
            "configs/paper.yaml",
            heuristic,
            [paper[col(f"paper_maac_s{s}")] for s in (0, 1)],
            "0, 1",
            "2 shared cores with AVX512-BF16, 4 runs at once, 1 thread each, bf16",
            "paper-schedule",
            runs=[f"results/paper-schedule/runs-2h/paper_maac_s{s}" for s in (0, 1)],
        ),
        Row(
            "IMAHAC",
            paper_world + ", Table 2's schedule",
            "configs/paper.yaml",
            heuristic,
            [paper[col(f"paper_imahac_s{s}")] for s in (0, 1)],
            "0, 1",
            "2 shared cores with AVX512-BF16, 4 runs at once, 1 thread each, bf16",
            "paper-schedule",
            runs=[f"results/paper-schedule/runs-2h/paper_imahac_s{s}" for s in (0, 1)],
        ),
        Row(
            "MAAC (`bundles/default`, 40 episodes)",
            small_world,
            "bundles/default.train.yaml",
            small["heuristic (40 ep)"][0],
            [small["bundle:default (40 ep)"]],
            "0",
            "2 shared cores, 1 thread (CPU not recorded)",
            "entropy-and-update-ratio",
            steps="0.30M",
            wall="14 min (no CSV committed)",
        ),
        Row(
            "IMAHAC (`reports/ablation-small`, 10 episodes)",
            small_world,
            "bundles/default.train.yaml",
            small_heuristic["heuristic (10 ep)"][0],
            [(float(ablation["imahac"]["score"]), float("nan"))],
            "0",
            "2 shared cores, 1 thread (CPU not recorded)",
            "../reports/ablation-small/README.md",
            steps=f"{int(ablation['imahac']['env_steps']) / 1e6:.2f}M",
            wall="not recorded",
        ),
    ]


HEAD = [
    "algorithm",
    "world",
    "config",
    "Score, mean over seeds ± 95 % CI",
    "% of the heuristic",
    "per seed (± 95 % CI over episodes)",
    "seeds",
    "env steps",
    "wall-clock per run",
    "machine",
    "experiment",
]

if __name__ == "__main__":
    print("| " + " | ".join(HEAD) + " |")
    print("|---" * len(HEAD) + "|")
    for row in rows():
        print("| " + " | ".join(row.cells()).replace("± nan", "(CI not recorded)") + " |")
