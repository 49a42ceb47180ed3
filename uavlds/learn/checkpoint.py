"""Checkpoints: atomic, resumable, and the entry points that other parts load policies with.

A run directory holds ``checkpoint.pt`` (networks, optimizers, RNG states, trainer counters,
the replay buffer's small state), ``checkpoint.prev.pt`` (the one before it), ``buffer/`` (the
replay rows, saved incrementally: each checkpoint writes only the rows pushed since the
previous one, as one chunk file; the chunks either checkpoint needs are kept) and ``best.pt``
(the networks of the best evaluation so far, ``train.keep_best``). Every file is written to a
temporary name and moved into place with ``os.replace``, chunks first, then the old
``checkpoint.pt`` becomes ``checkpoint.prev.pt`` and the new one takes its name, so a run
killed at any instant (kill -9 included) leaves a complete checkpoint, and a resume whose
``checkpoint.pt`` is unreadable (truncated by a full disk or a bad copy) or gone falls back to
the previous one (:func:`load_resumable`).

``load_policy(path)`` (``uavlds eval --checkpoint``) and ``load_actor(path)`` (policy export)
accept either a run directory (its ``checkpoint.pt``) or a checkpoint file (``best.pt``).
"""

from __future__ import annotations

import logging
import os
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import torch

from uavlds.config import WorldConfig, config_to_dict
from uavlds.layout import N_ACTIONS, ObservationLayout, sample_fleet_moves

log = logging.getLogger(__name__)

FORMAT = 1
CHECKPOINT_NAME = "checkpoint.pt"
PREVIOUS_NAME = "checkpoint.prev.pt"
BEST_NAME = "best.pt"
BUFFER_DIR = "buffer"


class CheckpointError(Exception):
    """A checkpoint is missing, unreadable or of another format."""

    user_error = True


def code_revision() -> str:
    """``git rev-parse HEAD`` of the source tree, or "unknown"."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        )
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def checkpoint_path(path: str | Path) -> Path:
    """The checkpoint file for a run directory or a file path."""
    path = Path(path)
    return path / CHECKPOINT_NAME if path.is_dir() else path


def _write_tmp(path: Path, write) -> Path:
    """Write ``path``'s new content to ``path.tmp``, flushed to disk; returns the temporary file."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())
    return tmp


def _atomic_write(path: Path, write) -> None:
    os.replace(_write_tmp(path, write), path)


def save_networks(path: Path, payload: dict[str, Any]) -> None:
    """Write a checkpoint without trainer state or buffer (``best.pt``, an untrained model)
    atomically: it can be evaluated, exported and warm-started from, not resumed."""
    _atomic_write(path, lambda f: torch.save(payload, f))


def save_checkpoint(run_dir: Path, payload: dict[str, Any], buffer=None, chunks: list | None = None) -> list:
    """Write ``payload`` (plus the buffer's new rows) atomically into ``run_dir``.

    ``chunks`` is the chunk list of the previous checkpoint ([start, stop, file] per chunk);
    the new list is returned and stored in the checkpoint. Chunks whose rows have all been
    overwritten in the ring are deleted after the checkpoint is in place.
    """
    run_dir.mkdir(parents=True, exist_ok=True)
    previous = list(chunks or [])  # what checkpoint.prev.pt will need
    chunks = list(previous)
    payload = dict(payload)
    if buffer is not None:
        bdir = run_dir / BUFFER_DIR
        bdir.mkdir(exist_ok=True)
        first_live = max(0, buffer.pushed - buffer.capacity)
        start = max(chunks[-1][1] if chunks else 0, first_live)
        if buffer.pushed > start:
            name = f"rows_{start:012d}_{buffer.pushed:012d}.npz"
            rows = buffer.rows(start, buffer.pushed)
            _atomic_write(bdir / name, lambda f: np.savez(f, **rows))
            chunks.append([start, buffer.pushed, name])
        live = [c for c in chunks if c[1] > first_live]
        payload["buffer"] = {"small": buffer.small_state(), "chunks": live}
    tmp = _write_tmp(run_dir / CHECKPOINT_NAME, lambda f: torch.save(payload, f))
    if (run_dir / CHECKPOINT_NAME).exists():
        os.replace(run_dir / CHECKPOINT_NAME, run_dir / PREVIOUS_NAME)
    os.replace(tmp, run_dir / CHECKPOINT_NAME)
    if buffer is not None:
        keep = {c[2] for c in payload["buffer"]["chunks"] + previous}
        for old in (run_dir / BUFFER_DIR).glob("rows_*.npz"):
            if old.name not in keep:
                old.unlink(missing_ok=True)
        return payload["buffer"]["chunks"]
    return chunks


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """The checkpoint's payload; raises :class:`CheckpointError` with a one-line reason."""
    file = checkpoint_path(path)
    if not file.is_file():
        raise CheckpointError(f"{path}: no checkpoint found (expected {file})")
    try:
        payload = torch.load(file, map_location="cpu", weights_only=False)
    except Exception as exc:  # a truncated or foreign file: say so, no traceback
        raise CheckpointError(f"{file}: not a readable checkpoint ({type(exc).__name__}: {exc})") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{file}: not a uavlds checkpoint of format {FORMAT}")
    for world in (payload.get("meta", {}).get("world"), payload.get("run_config", {}).get("world")):
        if isinstance(world, dict):  # written before world.rules existed: trained on uavlds-v1
            world.setdefault("rules", "uavlds-v1")
    return payload


def has_checkpoint(run_dir: Path) -> bool:
    """Whether the run directory holds a checkpoint to resume (the latest or the previous one)."""
    return (run_dir / CHECKPOINT_NAME).is_file() or (run_dir / PREVIOUS_NAME).is_file()


def load_resumable(run_dir: Path) -> dict[str, Any]:
    """The checkpoint to resume a run from: ``checkpoint.pt``, or where it is unreadable or
    missing, ``checkpoint.prev.pt`` (with a warning: the steps since it are trained again)."""
    try:
        return load_checkpoint(run_dir / CHECKPOINT_NAME)
    except CheckpointError as exc:
        previous = run_dir / PREVIOUS_NAME
        if not previous.is_file():
            raise
        log.warning("%s; resuming from the previous checkpoint, %s", exc, previous)
        return load_checkpoint(previous)


def restore_buffer(run_dir: Path, payload: dict[str, Any], buffer) -> list:
    """Refill ``buffer`` from the checkpoint's chunks; returns the chunk list."""
    info = payload["buffer"]
    small = info["small"]
    first_live = max(0, int(small["pushed"]) - buffer.capacity)
    for start, _stop, name in info["chunks"]:
        with np.load(run_dir / BUFFER_DIR / name) as data:
            rows = {k: data[k] for k in data.files}
        skip = max(0, first_live - start)
        buffer.write_rows(start + skip, {k: v[skip:] for k, v in rows.items()})
    buffer.load_small_state(small)
    return info["chunks"]


def make_meta(algo: str, seed: int, steps: int, world: WorldConfig) -> dict[str, Any]:
    """What a checkpoint says about itself (policy bundles copy it into their manifest)."""
    layout = ObservationLayout(world.n_uavs)
    return {
        "algo": algo,
        "seed": seed,
        "steps": steps,
        "world": config_to_dict(world),
        "code_revision": code_revision(),
        "layout_hash": layout.hash,
        "n_agents": world.n_uavs,
        "obs_dim": layout.size,
        "n_actions": N_ACTIONS,
    }


def build_from_payload(payload: dict[str, Any]):
    """Rebuild the algorithm object of a checkpoint, weights loaded."""
    from uavlds.learn.common.config import run_config_from_dict
    from uavlds.learn.registry import build

    rc = payload["run_config"]
    meta = payload["meta"]
    run = run_config_from_dict(rc["algo_name"], {k: rc[k] for k in ("train", "algo", "world")})
    algo = build(run.algo, run.algo_cfg, meta["n_agents"], meta["obs_dim"], meta["n_actions"], meta["seed"])
    algo.load_state_dict(payload["algo_state"])
    return algo, run


def warm_start(algo, path: str | Path, algo_name: str, n_agents: int) -> dict[str, Any]:
    """Copy a checkpoint's networks into ``algo`` (``train.init_from``); returns its meta.

    Every entry of the checkpoint's algorithm state that names one of ``algo``'s
    ``nn.Module`` attributes (actor, critic, their targets, ...) is loaded, strictly; the
    optimisers, RNG states and counters of ``algo`` are left as they are, so the run starts
    fresh from trained weights. The world may differ (that is the point: a curriculum), but
    the algorithm, its network sizes and the number of UAVs (the observation layout) must not.
    """
    try:
        payload = load_checkpoint(path)
    except CheckpointError as exc:
        raise CheckpointError(f"train.init_from: {exc}") from None
    meta = payload["meta"]
    if meta["algo"] != algo_name:
        raise CheckpointError(
            f"train.init_from: {path} was trained with {meta['algo']}, this run is {algo_name}; "
            "warm-start from a checkpoint of the same algorithm"
        )
    if meta["layout_hash"] != ObservationLayout(n_agents).hash:
        raise CheckpointError(
            f"train.init_from: {path} has {meta['n_agents']} UAVs' observations, this world "
            f"{n_agents}; warm-start from a checkpoint with the same world.n_uavs"
        )
    for key, state in payload["algo_state"].items():
        module = getattr(algo, key, None)
        if isinstance(module, torch.nn.Module):
            try:
                module.load_state_dict(state)
            except RuntimeError as exc:  # other sizes or switches: name the first mismatch
                first = str(exc).splitlines()[1].strip() if "\n" in str(exc) else str(exc)
                raise CheckpointError(
                    f"train.init_from: {path}: its {key} does not fit this run's ({first}); "
                    "the algo: network sizes and switches must match"
                ) from None
    return meta


def load_actor(path: str | Path) -> tuple[torch.nn.Module, dict[str, Any]]:
    """(actor, meta) of a checkpoint, for export.

    ``actor(obs (B, N, D) float32) -> logits (B, N, 7)``; ``actor.agent(i)`` is agent i's own
    actor, ``(B, D) -> (B, 7)``, built from standard layers. Both are in eval mode (BatchNorm
    uses its running statistics, as in rollouts). ``meta``: algo, seed, steps, world (dict),
    code_revision (of the training run), layout_hash, n_agents, obs_dim, n_actions.
    """
    payload = load_checkpoint(path)
    algo, _ = build_from_payload(payload)
    actor = algo.actor.eval()
    for p in actor.parameters():
        p.requires_grad_(False)
    return actor, dict(payload["meta"])


class CheckpointPolicy:
    """A checkpoint's actors: ``act(obs (E, N, D)) -> (E, N) int64``.

    Greedy (each agent's most likely move, as flightlink flies a bundle) unless
    ``sample_seed`` is given; then each move is drawn from the policy's distribution, as in
    training rollouts, by :func:`uavlds.layout.sample_moves` from a numpy generator seeded
    with it: the same draws as the checkpoint's sampling bundle (``uavlds export --sample``)
    with the same seed. A greedy policy that picks a move
    into an obstacle repeats it forever (the move does not happen, the observation stays the
    same); the sampled one shows what the exploring policy of training does.
    """

    def __init__(self, actor: torch.nn.Module, meta: dict[str, Any], sample_seed: int | None = None) -> None:
        self.actor, self.meta = actor, meta
        self.rng = None if sample_seed is None else np.random.default_rng(sample_seed)

    @torch.inference_mode()
    def act(self, obs: np.ndarray) -> np.ndarray:
        obs = np.ascontiguousarray(obs, dtype=np.float32)
        if obs.ndim != 3 or obs.shape[1:] != (self.meta["n_agents"], self.meta["obs_dim"]):
            raise CheckpointError(
                f"observation shape {obs.shape} does not fit the checkpoint "
                f"(E, {self.meta['n_agents']}, {self.meta['obs_dim']})"
            )
        device = next(self.actor.parameters()).device  # a training run's actor may be on a GPU
        logits = self.actor(torch.from_numpy(obs).to(device)).cpu().numpy()
        if self.rng is None:
            return logits.argmax(-1).astype(np.int64)
        return sample_fleet_moves(logits, self.rng)


def load_policy(path: str | Path, sample_seed: int | None = None) -> CheckpointPolicy:
    """The policy of a checkpoint (``uavlds eval --checkpoint PATH [--sample]``): greedy, or
    sampling from a generator seeded with ``sample_seed``."""
    return CheckpointPolicy(*load_actor(path), sample_seed=sample_seed)


def write_untrained_checkpoint(
    path: str | Path,
    algo: str = "imahac",
    world: WorldConfig | None = None,
    seed: int = 0,
    algo_overrides: dict | None = None,
) -> Path:
    """Save a freshly initialised model as a checkpoint (for tests of export and eval);
    ``algo_overrides`` are ``algo:`` fields of the run config."""
    from uavlds.learn.common.config import run_config_from_dict
    from uavlds.learn.registry import build

    world = world or WorldConfig()
    run = run_config_from_dict(algo, {"world": config_to_dict(world), "algo": algo_overrides or {}})
    layout = ObservationLayout(world.n_uavs)
    model = build(algo, run.algo_cfg, world.n_uavs, layout.size, N_ACTIONS, seed)
    payload = {
        "format": FORMAT,
        "meta": make_meta(algo, seed, 0, world),
        "run_config": run.to_dict(),
        "algo_state": model.state_dict(),
    }
    path = Path(path)
    if path.suffix != ".pt":
        path.mkdir(parents=True, exist_ok=True)
    file = checkpoint_path(path)
    save_networks(file, payload)
    return file
