"""``uavlds compare``: the paper's comparison (Table 3, Figs. 5-8) as one resumable command.

Every (algorithm, seed) pair is one training run of ``--budget`` env steps into
``OUT/runs/LABEL_sSEED``, followed by a greedy evaluation of its final checkpoint on the
same fixed evaluation worlds for every run (:func:`uavlds.evaluation.evaluate`, seed
``--eval-seed``). Runs execute on a backend (:mod:`uavlds.learn.backends`: a local process
pool, or a Ray cluster); a run that already has its result is not trained again, and an
interrupted one resumes from its checkpoint, so re-running the same command continues the
study. The report (:mod:`uavlds.learn.report`) is written to ``OUT/README.md`` at the end.

``OUT/runs/`` (checkpoints, replay buffers) is not meant to be committed; each finished run's
small files (result, config, CSVs) are copied to ``OUT/kept/NAME/``, which is. On a machine
where ``OUT/runs/`` did not survive, the same command copies them back and neither retrains
nor re-evaluates those runs; ``--report-only`` reports from them.

``--ablation`` runs IMAHAC with each of its four switches off in turn instead.

Counting: a run's budget is env steps summed over its parallel worlds, the same for on- and
off-policy learners (docs/baselines.md, "Counting env steps").
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import shlex
import shutil
import sys
import threading
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

DEFAULT_ALGOS = "imahac,maac,masac,mappo,maddpg,ddpg"
ABLATION_SWITCHES = ("fusion_actor", "dissimilarity", "pre_ln", "tt_per")
REFERENCE = "imahac"
PLAN_NAME = "study.json"
KEPT_DIR = "kept"
KEPT_FILES = (
    "result.json",
    "attempts.jsonl",
    "config.yaml",
    "train.csv",
    "eval.csv",
    "eval_sampled.csv",
    "demo.csv",
    "losses.csv",
)
"""What ``OUT/kept/NAME/`` keeps of a finished run: everything but its checkpoints and buffer."""


def register(commands) -> None:
    p = commands.add(
        "compare",
        "train and evaluate several algorithms x seeds on one budget, write a report (paper Table 3, Figs. 5-8)",
        _compare,
    )
    p.add_argument(
        "--algos", default=DEFAULT_ALGOS, help=f"comma-separated algorithms (default {DEFAULT_ALGOS})"
    )
    p.add_argument(
        "--ablation",
        action="store_true",
        help="IMAHAC with each of its four switches off in turn, and MAAC (all four off)",
    )
    p.add_argument("--seeds", type=int, default=5, help="seeds per algorithm: 0 .. N-1")
    p.add_argument("--budget", type=int, default=None, help="env steps per run (default: train.total_steps)")
    p.add_argument("--out", required=True, help="study directory, e.g. reports/tiny (runs go to OUT/runs/)")
    p.add_argument("--config", default=None, help="config YAML (train:, world:, and per-algorithm sections)")
    p.add_argument("--backend", choices=("local", "ray"), default="local", help="where runs execute")
    p.add_argument("--address", default=None, help="Ray cluster address HOST:PORT (default: start Ray here)")
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="runs at the same time (default: this machine's CPUs; with Ray the cluster's CPUs / --threads)",
    )
    p.add_argument(
        "--threads", type=int, default=1, help="torch threads per run (with Ray: CPUs reserved per run)"
    )
    p.add_argument(
        "--device",
        default="cpu",
        help="where each run's networks train: cpu (default), cuda[:i] (with Ray: one GPU reserved per run) "
        "or auto (CUDA where the run's node has one)",
    )
    p.add_argument("--eval-episodes", type=int, default=10, help="final evaluation episodes per run")
    p.add_argument("--eval-seed", type=int, default=20_250_521, help="seed of the fixed evaluation worlds")
    p.add_argument(
        "--sample",
        action="store_true",
        help="final evaluation with moves drawn from each policy (seeded), as in training; "
        "default: greedy. Changing it re-evaluates finished runs without retraining them",
    )
    p.add_argument("--title", default=None, help="report title (default: the --out name)")
    p.add_argument(
        "--mixed-code",
        action="store_true",
        help="continue a study whose runs were trained by other code (refused without it)",
    )
    p.add_argument(
        "--report-only",
        action="store_true",
        help="only rebuild OUT's report from its saved results (no training)",
    )


# ----------------------------------------------------------------------------- the plan


def variants(algos: list[str], ablation: bool) -> list[tuple[str, str, dict[str, Any]]]:
    """(label, algorithm, algo overrides) of every row of the study."""
    if ablation:
        return [
            (REFERENCE, REFERENCE, {}),
            *((f"{REFERENCE}-no_{s}", REFERENCE, {s: False}) for s in ABLATION_SWITCHES),
            ("maac", "maac", {}),  # all four off: the parent IMAHAC is measured against
        ]
    return [(a, a, {}) for a in algos]


def run_config_data(
    file_data: dict[str, Any], algo: str, overrides: dict[str, Any], budget: int
) -> dict[str, Any]:
    """The config dict of one run: the file's sections, the budget as ``total_steps``, and
    evaluation/checkpoint intervals (a tenth and a fifth of the budget) unless the file sets them."""
    train = dict(file_data.get("train") or {})
    train["total_steps"] = budget
    train.setdefault("eval_every", max(budget // 10, 1))
    train.setdefault("checkpoint_every", max(budget // 5, 1))
    data = {k: v for k, v in file_data.items() if k != "train"}
    data["train"] = train
    if overrides:
        data[algo] = {**(file_data.get(algo) or {}), **overrides}
    return data


def plan(args: argparse.Namespace) -> list:
    """The study's jobs; every run config is validated here, before anything starts."""
    from uavlds.cli import UserError
    from uavlds.config import ConfigError
    from uavlds.learn.backends import Job, code_version
    from uavlds.learn.common.config import TrainConfig, read_config_file, run_config_from_dict
    from uavlds.learn.registry import ALGORITHMS

    file_data: dict[str, Any] = {}
    if args.config:
        file_data = read_config_file(args.config)
        if not isinstance(file_data, dict):
            raise UserError(f"{args.config}: expected a mapping of sections")
    algos = [a.strip() for a in args.algos.split(",") if a.strip()]
    bad = [a for a in algos if a not in ALGORITHMS]
    if bad:
        raise UserError(f"--algos: unknown algorithm {bad[0]!r} (known: {', '.join(ALGORITHMS)})")
    if args.seeds < 1 or args.eval_episodes < 1:
        raise UserError("--seeds and --eval-episodes: must be at least 1")
    budget = args.budget or (file_data.get("train") or {}).get("total_steps") or TrainConfig().total_steps
    if budget < 1:
        raise UserError(f"--budget: must be positive, got {budget}")
    runs = Path(args.out).resolve() / "runs"
    code = code_version()
    jobs = []
    for label, algo, overrides in variants(algos, args.ablation):
        data = run_config_data(file_data, algo, overrides, budget)
        try:
            run = run_config_from_dict(algo, data)
        except ConfigError as exc:
            where = f"{args.config}: " if args.config else ""
            raise UserError(f"{where}{label}: {exc}") from None
        for seed in range(args.seeds):
            jobs.append(
                Job(
                    label=label,
                    algo=algo,
                    seed=seed,
                    config=run.to_dict(),
                    run_dir=str(runs / f"{label}_s{seed}"),
                    eval_episodes=args.eval_episodes,
                    eval_seed=args.eval_seed,
                    eval_sample=args.sample,
                    threads=args.threads,
                    device=args.device,
                    code=code,
                    extra={"overrides": overrides},
                )
            )
    # seed-major order: a study cut short still has every algorithm, with fewer seeds
    return sorted(jobs, key=lambda j: j.seed)


# ----------------------------------------------------------------------------- progress


def _last_env_step(run_dir: Path) -> int:
    """env_step of the last row of a run's train.csv (0 when none yet)."""
    path = run_dir / "train.csv"
    try:
        with open(path, "rb") as f:
            f.seek(max(0, path.stat().st_size - 400))
            last = f.read().decode(errors="replace").strip().splitlines()[-1]
        return int(last.split(",", 1)[0]) if last[:1].isdigit() else 0
    except (OSError, ValueError, IndexError):
        return 0


class StudyProgress:
    """One tqdm bar over every env step of the study, fed from the runs' train.csv files.

    It is also a text stream: whole lines written to it print above the bar. The study
    makes it ``sys.stdout`` while the runs go, so that every line meant for the user (the
    backend's notes, and the messages Ray itself prints to a driver, e.g. a node marked
    dead) lands above the bar instead of through it."""

    def __init__(self, jobs: list, finished: set[str]) -> None:
        from tqdm import tqdm

        self.pending, self.lock = "", threading.Lock()  # a line not yet ended; writers are threads
        self.jobs, self.finished, self.failed = jobs, set(finished), 0
        self.budget = {j.run_dir: j.config["train"]["total_steps"] for j in jobs}
        self.bar = tqdm(total=sum(self.budget.values()), unit="step", dynamic_ncols=True, desc="study")
        self.tick()

    def tick(self) -> None:
        done = {j.run_dir: self.budget[j.run_dir] for j in self.jobs if j.run_dir in self.finished}
        trained = {
            j.run_dir: min(_last_env_step(Path(j.run_dir)), self.budget[j.run_dir])
            for j in self.jobs
            if j.run_dir not in self.finished
        }
        # a run at its budget but not finished is in its final evaluation (minutes, no new rows)
        evaluating = sum(trained[d] == self.budget[d] for d in trained)
        self.bar.n = sum(done.values()) + sum(trained.values())
        self.bar.set_postfix(
            runs=f"{len(self.finished)}/{len(self.jobs)}",
            evaluating=evaluating,
            failed=self.failed,
            refresh=False,
        )
        self.bar.refresh()

    def done(self, job, ok: bool) -> None:
        if ok:
            self.finished.add(job.run_dir)
        else:
            self.failed += 1
        self.tick()

    def write(self, text: str) -> int:
        with self.lock:
            *lines, self.pending = (self.pending + text).split("\n")
            for line in lines:
                self.bar.write(line, file=self.bar.fp)
        return len(text)

    def flush(self) -> None:
        self.bar.fp.flush()

    def close(self) -> None:
        self.bar.close()


# ----------------------------------------------------------------------------- the command


def other_code(jobs: list) -> dict[str, set[str]]:
    """Runs of the study with an attempt by other code than this (run name -> source hashes;
    "unknown" for attempts that did not record it), from their ``attempts.jsonl``."""
    from uavlds.learn.backends import ATTEMPTS_NAME

    found = {}
    for job in jobs:
        path = Path(job.run_dir) / ATTEMPTS_NAME
        lines = path.read_text().splitlines() if path.exists() else []
        hashes = {json.loads(line).get("code", "unknown") for line in lines if line.strip()}
        if hashes - {job.code["hash"]}:
            found[job.name] = hashes - {job.code["hash"]}
    return found


def keep_run(run_dir: Path) -> None:
    """Copy a finished run's :data:`KEPT_FILES` to ``OUT/kept/NAME/`` (``run_dir`` is ``OUT/runs/NAME``)."""
    kept = run_dir.parent.parent / KEPT_DIR / run_dir.name
    kept.mkdir(parents=True, exist_ok=True)
    for name in KEPT_FILES:
        if (run_dir / name).exists():
            shutil.copy2(run_dir / name, kept / name)


def restore_kept(out: Path, names: list[str]) -> list[str]:
    """Copy the kept files of runs that ``OUT/runs/`` has neither a result nor a checkpoint of
    back into it (a study resumed on another machine, from the committed copies); returns
    their names."""
    from uavlds.learn.backends import RESULT_NAME
    from uavlds.learn.checkpoint import has_checkpoint

    restored = []
    for name in names:
        kept, run_dir = out / KEPT_DIR / name, out / "runs" / name
        if (
            (kept / RESULT_NAME).exists()
            and not (run_dir / RESULT_NAME).exists()
            and not has_checkpoint(run_dir)
        ):
            run_dir.mkdir(parents=True, exist_ok=True)
            for path in kept.iterdir():
                shutil.copy2(path, run_dir / path.name)
            restored.append(name)
    return restored


def add_heuristic(study: dict[str, Any]) -> dict[str, Any]:
    """``study`` (a plan, as written to ``study.json``) with the scripted heuristic
    (:mod:`uavlds.heuristic`) flown where its runs are evaluated, the yardstick the report
    gives their Scores against: ``heuristic``, the per-episode metrics of the final
    evaluation's worlds (the first row's world), and ``heuristic_training_eval``, label ->
    mean Score on the worlds of that row's evaluations during training."""
    from uavlds.heuristic import HeuristicPolicy
    from uavlds.learn.backends import final_evaluation
    from uavlds.learn.common.config import run_config_from_dict
    from uavlds.learn.time_to_score import heuristic_score

    runs = {label: run_config_from_dict(c["algo_name"], c) for label, c in study["configs"].items()}
    first = next(iter(runs.values()))

    def policy(env) -> HeuristicPolicy:  # one per evaluation world
        return HeuristicPolicy(env.world)

    final = final_evaluation(policy, first.world, study["eval_episodes"], study["eval_seed"], "heuristic")
    by_worlds: dict[str, float] = {}
    training = {}
    for label, run in runs.items():
        key = json.dumps([study["configs"][label]["world"], run.train.eval_episodes, run.train.eval_seed])
        if key not in by_worlds:
            by_worlds[key] = heuristic_score(run.world, run.train.eval_episodes, run.train.eval_seed)
        training[label] = by_worlds[key]
    return {**study, "heuristic": final, "heuristic_training_eval": training}


def _compare(args: argparse.Namespace) -> int:
    from uavlds.cli import UserError
    from uavlds.learn.backends import make_backend, read_result
    from uavlds.learn.report import write_report

    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(name)s: %(message)s")
    out = Path(args.out)
    if args.report_only:
        if not (out / PLAN_NAME).exists():
            raise UserError(f"{out}: no {PLAN_NAME} here; run the study first")
        study = json.loads((out / PLAN_NAME).read_text())
        if "heuristic_training_eval" not in study:  # a study from before the heuristic's rows
            (out / PLAN_NAME).write_text(json.dumps(add_heuristic(study), indent=1))
        restore_kept(out, study["runs"])
        print(f"wrote {write_report(out)}")
        return 0
    jobs = plan(args)
    restored = restore_kept(out, [j.name for j in jobs])
    if restored:
        print(f"{len(restored)} finished runs copied back from {out / KEPT_DIR}")
    mixed = other_code(jobs)
    if mixed and not args.mixed_code:
        name, hashes = next(iter(mixed.items()))
        raise UserError(
            f"{out}: {len(mixed)} runs were trained by other code (e.g. {name}: source {', '.join(sorted(hashes))}; "
            f"this is {jobs[0].code['hash']}); a study mixes no code versions: pick a new --out, "
            "or pass --mixed-code to continue anyway"
        )
    out.mkdir(parents=True, exist_ok=True)
    study = {
        "title": args.title or out.name,
        "labels": list(dict.fromkeys(j.label for j in jobs)),
        "seeds": args.seeds,
        "budget": jobs[0].config["train"]["total_steps"],
        "eval_episodes": args.eval_episodes,
        "eval_seed": args.eval_seed,
        "eval_sample": args.sample,
        "reference": REFERENCE,
        "ablation": args.ablation,
        "configs": {j.label: j.config for j in jobs},
        "runs": [Path(j.run_dir).name for j in jobs],
        "command": shlex.join(["uavlds", *sys.argv[1:]]),
        "code": jobs[0].code,
    }
    study = add_heuristic(study)
    (out / PLAN_NAME).write_text(json.dumps(study, indent=1))
    failures: list[str] = []
    todo = [j for j in jobs if read_result(j) is None]
    for job in jobs:
        if job not in todo:
            keep_run(Path(job.run_dir))
    print(
        f"{len(jobs)} runs, {len(jobs) - len(todo)} already finished; {len(todo)} to train on {args.backend}"
    )
    progress = StudyProgress(jobs, {j.run_dir for j in jobs if j not in todo})
    backend = make_backend(args.backend, args.workers, args.address)
    try:
        with contextlib.redirect_stdout(progress):
            for job, result, error in backend.run(todo, progress.tick) if todo else ():
                progress.done(job, result is not None)
                if result is not None:
                    keep_run(Path(job.run_dir))
                if error:
                    failures.append(f"{job.name}: {error}")
                    print(f"FAILED {job.name}: {error}")
    finally:
        progress.close()
    print("writing the report (tables and figures from every run's results)...", flush=True)
    readme = write_report(out)
    print(f"wrote {readme}")
    for line in failures:
        print(f"failed: {line}")
    return 1 if failures else 0
