"""Rebuild one experiment's tables and figures under results/, optionally copying fresh runs in.

Usage (from the repository root):

    .venv/bin/python results/collect.py EXPERIMENT            # from the committed copies
    .venv/bin/python results/collect.py EXPERIMENT --runs runs   # copy runs/<name> in first
    .venv/bin/python results/collect.py --list

Each experiment (a folder of results/) owns some run folders. With ``--runs DIR``, every owned
run that has a DIR/<name>/tb/ (a training run's directory: train it with ``--out DIR/<name>``)
is copied in first: train.csv, eval.csv, eval_sampled.csv, demo.csv and config.yaml, and the
TensorBoard losses (entropy, Q mean, critic loss) as losses.csv. Then, from the copies:

* score_by_steps.md: one row per run, the mean Score per training episode in env-step buckets
  (empty where a bucket has fewer than 10 episodes), and the mean entropy and Q over
  100k-150k steps (where the early comparisons are made) and 300k-500k steps (where IMAHAC's
  seeds that stall have parted from those that learn);
* q_loss_by_steps.md: the mean critic loss in the same buckets (it climbs in every IMAHAC run
  that stalls or forgets: results/critic-divergence/);
* the figures, each one ``uavlds plot`` call.
"""

import argparse
import csv
import shutil
from pathlib import Path

from uavlds.learn.plot import plot_runs, read_losses

RESULTS = Path(__file__).resolve().parent
EDGES = [0, 50_000, 100_000, 150_000, 200_000, 300_000, 400_000, 500_000, 700_000]
EDGES += [1_000_000, 1_300_000, 1_600_000, 2_000_000]
LOSS_NAMES = ["entropy", "q_mean", "q_loss"]
LOSS_WINDOWS = [(100_000, 150_000), (300_000, 500_000)]

# Run folders by the experiment that owns them (paths relative to results/).
DENSE = "paper-world-dense-schedule"
MAAC_095 = [f"{DENSE}/pbox_maac_s{s}" for s in (0, 1)]
IMAHAC_095 = [f"{DENSE}/pbox_imahac_s{s}" for s in (0, 1)]
NO_IS = [f"imahac-vs-maac-paper-world/imahac-tuned-no_is_s{s}" for s in range(6)]
MAAC = [f"imahac-vs-maac-paper-world/maac_s{s}" for s in (0, 1)]
HUBER = [f"huber-critic-loss/imahac-tuned-no_is-huber_s{s}" for s in (1, 3)]
DEMO2 = [f"demonstration-worlds/imahac-tuned-no_is-demo2_s{s}" for s in (1, 2, 3, 4)]
IS = [f"is-correction/imahac-tuned_s{s}" for s in (1, 3)]
IS_FP32 = [f"is-correction/imahac-tuned-fp32_s{s}" for s in (0, 2)]
MASAC_RUNS = [
    f"masac-small-world/{v}_s{s}"
    for v, seeds in [("h0.3", (0, 1)), ("h0.5", (0,)), ("alpha0.1", (0, 1, 2))]
    + [("h0.5-one-critic", (0,)), ("alpha0.1-one-critic", (0, 1))]
    for s in seeds
]
GUMBEL_RUNS = [f"maddpg-ddpg-small-world/{a}-lr1e-3_s0" for a in ("maddpg", "ddpg")]
SWITCH = "imahac-switch-costs"
READINGS = "imahac-tuned-readings"

# Curves of training episodes: groups (mean, min-max band) or one line per run.
TRAIN = {"source": "train", "smooth": 10, "metrics": ["score", "uav_collisions"]}
SEEDS = {"source": "train", "smooth": 10, "per_run": True, "metrics": ["score", "big_delivered"]}
PAPER = ["return_sum", "score", "building_collisions", "uav_collisions"]


def _runs(exp: str, *names: str) -> list[str]:
    return [f"{exp}/{n}" for n in names]


QUICK = _runs("quick-config", "base_s0", "v2_s0", "v2maac_s0", "v3imahac_s0", "v3maac_s0", "v4imahac_s0")
QUICK += _runs("quick-config", "v4maac_s0", "quick_maac_s1", "quick_maac_s2")
QUICK_SHOWN = _runs("quick-config", "base_s0", "v4imahac_s0", "v4maac_s0", "quick_maac_s1", "quick_maac_s2")


# experiment -> runs it owns, runs in its tables, and figures (file, runs, plot_runs arguments)
EXPERIMENTS: dict[str, dict] = {
    "paper-schedule": {
        # runs/<name> is copied into runs-2h/ only: the 68-minute runs have the same names
        "owns": [f"paper-schedule/runs-2h/paper_{a}_s{s}" for a in ("imahac", "maac") for s in (0, 1)],
        "figures": [
            (
                f"curves_eval_{t}.png",
                [f"paper-schedule/runs-{t}/paper_{a}_s{s}" for a in ("imahac", "maac") for s in (0, 1)],
                kw,
            )
            for t in ("2h", "68min")
            for kw in [{"source": "eval", "metrics": PAPER}]
        ]
        + [
            (
                f"curves_train_{t}.png",
                [f"paper-schedule/runs-{t}/paper_{a}_s{s}" for a in ("imahac", "maac") for s in (0, 1)],
                kw,
            )
            for t in ("2h", "68min")
            for kw in [{"source": "train", "smooth": 20, "metrics": PAPER}]
        ],
    },
    "learner-sanity": {"owns": ["learner-sanity/imahac_s0"]},
    "quick-config": {
        "owns": QUICK,
        "figures": [
            (
                "curves_sampled.png",
                QUICK_SHOWN,
                {"source": "eval_sampled", "metrics": ["score"], "per_run": True},
            ),
            (
                "curves_train.png",
                QUICK_SHOWN,
                {"source": "train", "smooth": 20, "metrics": ["score"], "per_run": True},
            ),
        ],
    },
    "entropy-and-update-ratio": {
        "owns": _runs(
            "entropy-and-update-ratio",
            "refsched_imahac_s0",
            "rs10_imahac_s0",
            "demo_imahac_s0",
            "small5_s0",
            "small5rs10_s0",
            "small5anneal_s0",
            "small5rs10_imahac_s1",
            "small5rs10_maac_s0",
        ),
    },
    DENSE: {
        "owns": MAAC_095
        + IMAHAC_095
        + _runs(DENSE, "phub_maac_s0", "pbox_imahac-no_pre_ln_s0", "lnhead_imahac_s0"),
        "tables": MAAC_095 + IMAHAC_095 + _runs(DENSE, "phub_maac_s0", "pbox_imahac-no_pre_ln_s0"),
        "figures": [
            (
                "curves_train.png",
                IMAHAC_095 + MAAC_095,
                {
                    "source": "train",
                    "smooth": 20,
                    "metrics": ["score", "small_delivered", "big_delivered", "uav_collisions"],
                },
            ),
            (
                "travel_target_control.png",
                [MAAC_095[0], f"{DENSE}/phub_maac_s0"],
                {"source": "train", "smooth": 10, "metrics": ["score", "return_sum"]},
            ),
        ],
    },
    SWITCH: {
        "owns": _runs(
            SWITCH,
            "maac+fusion_actor_s0",
            "maac+dissimilarity_s0",
            "maac+pre_ln_s0",
            "maac+tt_per_s0",
            "maac+pre_ln-before_act_s0",
            "maac+pre_ln-ln_no_decay_s0",
            "maac+pre_ln-fc1_no_decay_s0",
            "maac+pre_ln-q_lr3e-4_s0",
            "maac+pre_ln_attention_s0",
            "maac+tt_per-is0.4_s0",
            "maac+tt_per-is0.4-uniform_policy_batch_s0",
            "maac+tt_per-is1_s0",
            "maac+tt_per-max_stored-is1_s0",
            "maac+tt_per-abs_s0",
            "maac+tt_per-sigma0_s0",
            "imahac-is1_s0",
            "imahac-no_pre_ln-is1_s0",
            "imahac-no_pre_ln-no_tt_per_s0",
            "imahac-no_pre_ln-no_tt_per_s1",
            "imahac-ln_attention-per_abs_s0",
            "imahac-ln_attention-per_abs_s1",
            "imahac-ln_attention-no_tt_per_s0",
        ),
        "tables": MAAC_095 + IMAHAC_095 + ["<owns>"],
        "figures": [
            (
                "one_switch_on.png",
                MAAC_095
                + IMAHAC_095
                + _runs(
                    SWITCH, *(f"maac+{s}_s0" for s in ("dissimilarity", "fusion_actor", "pre_ln", "tt_per"))
                ),
                TRAIN,
            ),
            (
                "pre_ln_placement.png",
                MAAC_095 + _runs(SWITCH, "maac+pre_ln_s0", "maac+pre_ln_attention_s0"),
                TRAIN,
            ),
            (
                "tt_per_variants.png",
                MAAC_095
                + _runs(
                    SWITCH,
                    "maac+tt_per_s0",
                    "maac+tt_per-abs_s0",
                    "maac+tt_per-is1_s0",
                    "maac+tt_per-sigma0_s0",
                ),
                TRAIN,
            ),
            (
                "imahac_readings.png",
                MAAC_095
                + IMAHAC_095
                + _runs(
                    SWITCH,
                    "imahac-ln_attention-per_abs_s0",
                    "imahac-no_pre_ln-no_tt_per_s0",
                    "maac+pre_ln_attention_s0",
                    "imahac-ln_attention-no_tt_per_s0",
                ),
                TRAIN,
            ),
        ],
    },
    READINGS: {
        "owns": _runs(
            READINGS,
            "imahac-tuned-shared_grad_s0",
            "imahac-tuned-shared_grad_s1",
            "imahac-tuned-shared_grad-no_dissimilarity_s0",
            "imahac-tuned-shared_grad-uniform_replay_s0",
        ),
        "tables": ["<owns>"] + NO_IS[:2],
        "figures": [
            (
                "imahac_tuned.png",
                MAAC_095
                + IMAHAC_095
                + [f"{SWITCH}/imahac-ln_attention-per_abs_s{s}" for s in (0, 1)]
                + _runs(READINGS, "imahac-tuned-shared_grad_s0", "imahac-tuned-shared_grad_s1")
                + NO_IS[:2],
                TRAIN,
            ),
            (
                "imahac_tuned_ablation.png",
                MAAC_095
                + _runs(READINGS, "imahac-tuned-shared_grad_s0", "imahac-tuned-shared_grad_s1")
                + NO_IS[:1]
                + _runs(
                    READINGS,
                    "imahac-tuned-shared_grad-no_dissimilarity_s0",
                    "imahac-tuned-shared_grad-uniform_replay_s0",
                ),
                TRAIN,
            ),
        ],
    },
    "imahac-vs-maac-paper-world": {
        "owns": NO_IS + MAAC,
        "tables": NO_IS + MAAC,
        "figures": [
            ("imahac_tuned_4seeds.png", MAAC_095 + NO_IS[:4], TRAIN),
            (
                "imahac_tuned_eval_sampled.png",
                NO_IS[2:4],
                {"source": "eval_sampled", "metrics": ["score", "return_sum"]},
            ),
            ("six_seeds_score.png", NO_IS + MAAC, SEEDS),
            (
                "seeds_losses.png",
                NO_IS[:4] + MAAC + HUBER,
                {"source": "losses", "smooth": 50, "per_run": True, "metrics": ["entropy", "q_mean"]},
            ),
        ],
    },
    "huber-critic-loss": {
        "owns": HUBER,
        "tables": HUBER + NO_IS[:4] + MAAC,
        "figures": [("maac_imahac_huber.png", MAAC + NO_IS[:4] + HUBER, TRAIN)],
    },
    "demonstration-worlds": {
        "owns": DEMO2,
        "tables": DEMO2 + [NO_IS[1], NO_IS[3]] + MAAC,
        "figures": [("demo2.png", DEMO2 + NO_IS, SEEDS)],
    },
    "critic-divergence": {
        "tables": NO_IS + DEMO2 + HUBER + MAAC,
        "figures": [
            (
                "critic_loss_one_demo.png",
                NO_IS + MAAC,
                {"source": "losses", "smooth": 50, "per_run": True, "metrics": ["q_loss", "q_mean"]},
            ),
            (
                "critic_loss_demo2_huber.png",
                DEMO2 + HUBER + MAAC,
                {"source": "losses", "smooth": 50, "per_run": True, "metrics": ["q_loss", "q_mean"]},
            ),
        ],
    },
    "masac-small-world": {
        "owns": MASAC_RUNS,
        "tables": MASAC_RUNS,
        "figures": [
            (
                "masac_sampled_eval.png",
                MASAC_RUNS,
                {"source": "eval_sampled", "per_run": True, "metrics": ["score", "return_sum"]},
            ),
            (
                "masac_losses.png",
                MASAC_RUNS,
                {"source": "losses", "smooth": 50, "per_run": True, "metrics": ["entropy", "q_mean"]},
            ),
        ],
    },
    "maddpg-ddpg-small-world": {
        "owns": GUMBEL_RUNS,
        "tables": GUMBEL_RUNS,
        "figures": [
            (
                "sampled_eval.png",
                GUMBEL_RUNS,
                {"source": "eval_sampled", "per_run": True, "metrics": ["score", "return_sum"]},
            ),
        ],
    },
    "is-correction": {
        "owns": IS + IS_FP32,
        "tables": IS_FP32 + IS + NO_IS + MAAC,
        "figures": [
            ("is.png", IS + [NO_IS[1], NO_IS[3]] + HUBER, SEEDS),
            ("is_four_seeds.png", IS_FP32 + IS + NO_IS, SEEDS),
            (
                "is_four_seeds_losses.png",
                IS_FP32 + IS + NO_IS,
                {"source": "losses", "smooth": 50, "per_run": True, "metrics": ["q_loss", "entropy"]},
            ),
        ],
    },
}


def copy_run(run: Path, dest: Path) -> None:
    """Copy a training run's CSVs and config into ``dest``, its TensorBoard losses as losses.csv."""
    dest.mkdir(parents=True, exist_ok=True)
    for name in ("train.csv", "eval.csv", "eval_sampled.csv", "demo.csv", "config.yaml"):
        if (run / name).is_file():
            shutil.copy(run / name, dest / name)
    losses = read_losses(run)
    with open(dest / "losses.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["env_step", *LOSS_NAMES])
        for i, step in enumerate(losses["env_step"]):
            w.writerow([int(step)] + [f"{losses[name][i]:.4g}" for name in LOSS_NAMES])


def _rows(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    with open(path) as f:
        return list(csv.DictReader(f))


def _mean(rows: list[dict[str, str]], key: str) -> str:
    return f"{sum(float(r[key]) for r in rows) / len(rows):.2f}" if rows else ""


def _by_steps(rows: list[dict[str, str]], key: str) -> list[str]:
    """The mean of ``key`` in each env-step bucket of EDGES ("" where fewer than 10 rows)."""
    cells = []
    for a, b in zip(EDGES, EDGES[1:]):
        bucket = [r for r in rows if a <= int(r["env_step"]) < b]
        cells.append(_mean(bucket, key) if len(bucket) >= 10 else "")
    return cells


BUCKETS = " | ".join(f"{a // 1000}–{b // 1000}k" for a, b in zip(EDGES, EDGES[1:]))


def score_table(runs: list[Path]) -> str:
    """Score per training episode by env steps; entropy and Q mean in LOSS_WINDOWS."""
    windows = [f"{a // 1000}–{b // 1000}k" for a, b in LOSS_WINDOWS]
    loss_head = " | ".join(f"entropy {w} | Q mean {w}" for w in windows)
    n_cols = len(EDGES) + 2 * len(LOSS_WINDOWS)
    lines = [f"| run | {BUCKETS} | {loss_head} |", "|---" * n_cols + "|"]
    for d in runs:
        cells = _by_steps(_rows(d / "train.csv"), "score")
        losses = _rows(d / "losses.csv")
        for a, b in LOSS_WINDOWS:
            window = [r for r in losses if a <= int(r["env_step"]) < b]
            cells += [_mean(window, "entropy"), _mean(window, "q_mean")]
        lines.append(f"| {d.name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def q_loss_table(runs: list[Path]) -> str:
    """The mean critic loss per update by env steps."""
    lines = [f"| run | {BUCKETS} |", "|---" * len(EDGES) + "|"]
    for d in runs:
        lines.append(f"| {d.name} | " + " | ".join(_by_steps(_rows(d / "losses.csv"), "q_loss")) + " |")
    return "\n".join(lines) + "\n"


def collect(name: str, runs_dir: Path | None) -> None:
    spec = EXPERIMENTS[name]
    owns = spec.get("owns", [])
    if runs_dir is not None:
        for run in owns:
            src = runs_dir / Path(run).name
            if (src / "tb").is_dir():
                copy_run(src, RESULTS / run)
                print(f"copied {src} -> results/{run}")
    out = RESULTS / name
    tables = [r for t in spec.get("tables", []) for r in (owns if t == "<owns>" else [t])]
    if tables:
        dirs = [RESULTS / r for r in tables]
        (out / "score_by_steps.md").write_text(score_table(dirs))
        if any((d / "losses.csv").is_file() for d in dirs):
            (out / "q_loss_by_steps.md").write_text(q_loss_table(dirs))
    for file, runs, kw in spec.get("figures", []):
        kw = dict(kw)
        plot_runs([str(RESULTS / r) for r in runs], str(out / file), kw.pop("metrics"), **kw)
        print(f"wrote results/{name}/{file}")


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("experiment", nargs="?", choices=sorted(EXPERIMENTS))
    p.add_argument("--runs", type=Path, help="copy the experiment's runs in from this directory first")
    p.add_argument("--list", action="store_true", help="list the experiments")
    args = p.parse_args()
    if args.list or not args.experiment:
        print("\n".join(sorted(EXPERIMENTS)))
    else:
        collect(args.experiment, args.runs)
