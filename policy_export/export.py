"""Checkpoint -> policy bundle: ONNX export of each agent's actor, parity checks, manifest.

Each agent's actor ``(B, D) -> (B, 7)`` is wrapped to also output its greedy action and
exported with the dynamo exporter (``torch.onnx.export(dynamo=True)``; the legacy TorchScript
exporter is deprecated in torch 2.13) as one self-contained file with a dynamic batch
dimension. ONNX Runtime must then reproduce torch on a parity set drawn from rollouts in the
bundle's world and from the edges of the observation space: the same greedy action on every
observation and logits within ``LOGIT_ATOL + LOGIT_RTOL * |logit|``. Optional fp16 / int8
variants are kept only where their greedy action agrees on at least ``MIN_VARIANT_AGREEMENT``
of the parity set. Everything is written to a temporary directory next to the output and moved
into place only once every check passed, so a failed export leaves no bundle behind.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import logging
import os
import shutil
import subprocess
import tempfile
import warnings
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort
import torch
from torch import nn
from tqdm import tqdm

from policy_export.bundle import (
    ACTION_SELECTIONS,
    FORMAT_VERSION,
    INPUT_NAME,
    MANIFEST,
    OUTPUT_NAMES,
    AgentPolicy,
    io_spec,
    sha256_file,
    verify_bundle,
    write_manifest,
)
from uavlds.config import WorldConfig, config_from_dict, config_to_dict
from uavlds.layout import N_ACTIONS, ObservationLayout

log = logging.getLogger(__name__)

EXPORT_OPSET = 18
"""Opset written by the exporter (the dynamo exporter's native one)."""
LOGIT_ATOL = 1e-4
LOGIT_RTOL = 1e-4
"""fp32 parity: |logit_onnx - logit_torch| <= LOGIT_ATOL + LOGIT_RTOL * |logit_torch| everywhere."""
MIN_VARIANT_AGREEMENT = 0.999
"""An fp16 / int8 variant is kept only if its greedy action agrees on this share of the parity set."""


class ExportError(Exception):
    """The export cannot proceed (bad checkpoint, existing output, layout skew); nothing was written."""

    user_error = True


class ParityError(ExportError):
    """ONNX Runtime does not reproduce torch on the parity set; no bundle was written."""


@dataclass(frozen=True)
class Parity:
    """How one ONNX model compares with torch on the parity set."""

    n_observations: int
    greedy_agreement: float
    """Share of observations where ONNX's greedy action equals torch's argmax."""
    max_abs_logit_diff: float
    logits_within_tolerance: bool


class _GreedyActor(nn.Module):
    """Agent actor -> (logits, greedy action): the graph the bundle ships."""

    def __init__(self, actor: nn.Module) -> None:
        super().__init__()
        self.actor = actor

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        logits = self.actor(obs)
        return logits, torch.argmax(logits, dim=-1)


@contextlib.contextmanager
def _quiet_exporter() -> Iterator[None]:
    """Hide the exporter's chatter (deprecation warnings, missing-torchvision notices)."""
    noisy = logging.getLogger("torch.onnx._internal.exporter._registration")
    level = noisy.level
    noisy.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            warnings.simplefilter("ignore", DeprecationWarning)
            yield
    finally:
        noisy.setLevel(level)


def export_onnx(actor: nn.Module, path: Path, obs_size: int) -> None:
    """Write ``actor`` ((B, D) -> (B, 7)) as one ONNX file with weights inside and a dynamic batch."""
    model = _GreedyActor(actor).eval()
    example = (torch.zeros(2, obs_size),)
    with _quiet_exporter(), torch.no_grad():
        torch.onnx.export(
            model,
            example,
            str(path),
            input_names=[INPUT_NAME],
            output_names=list(OUTPUT_NAMES),
            dynamic_shapes={"obs": {0: torch.export.Dim("batch")}},
            opset_version=EXPORT_OPSET,
            dynamo=True,
            external_data=False,
            verbose=False,
        )
    strays = [p.name for p in path.parent.iterdir() if p.name.startswith(path.name) and p != path]
    if strays:  # an external-data file would not travel with the manifest's hashes
        raise ExportError(
            f"{path}: the exporter wrote extra files {strays}; expected one self-contained file"
        )


def fp16_variant(src: Path, dst: Path) -> None:
    """float16 weights and arithmetic, float32 inputs and outputs (onnxruntime's converter)."""
    import onnx
    from onnxruntime.transformers.float16 import convert_float_to_float16

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "the model is already fp16" notices
        model = convert_float_to_float16(onnx.load(str(src)), keep_io_types=True)
    onnx.save(model, str(dst))


def int8_variant(src: Path, dst: Path) -> None:
    """int8 weights, activations quantised per call (onnxruntime's dynamic quantisation)."""
    from onnxruntime.quantization import QuantType, quantize_dynamic

    root = logging.getLogger()  # quantize_dynamic warns on the root logger about pre-processing
    level = root.level
    root.setLevel(logging.ERROR)
    try:
        quantize_dynamic(str(src), str(dst), weight_type=QuantType.QInt8)
    finally:
        root.setLevel(level)


VARIANT_WRITERS = {"fp16": fp16_variant, "int8": int8_variant}


def parity_check(actor: nn.Module, model: Path, obs: np.ndarray) -> Parity:
    """Compare ONNX Runtime (``model``) with torch (``actor``) on ``obs`` (M, D) float32."""
    policy = AgentPolicy(model, obs.shape[1])
    with torch.no_grad():
        ref = actor(torch.from_numpy(obs)).numpy()
    logits, greedy = policy.session.run(list(OUTPUT_NAMES), {INPUT_NAME: obs})
    diff = np.abs(logits - ref)
    return Parity(
        n_observations=len(obs),
        greedy_agreement=float(np.mean(greedy == ref.argmax(axis=1))),
        max_abs_logit_diff=float(diff.max()),
        logits_within_tolerance=bool(np.all(diff <= LOGIT_ATOL + LOGIT_RTOL * np.abs(ref))),
    )


def rollout_observations(
    actor: nn.Module, cfg: WorldConfig, *, n_envs: int = 24, steps: int = 96, seed: int = 0
) -> np.ndarray:
    """Observations from rollouts in ``cfg``'s world: (n_envs * steps * N, D) float32.

    A third of the worlds act uniformly at random, a third follow the actor's greedy action
    and a third the scripted planner (``uavlds.heuristic``, which picks up and delivers
    boxes), the last two with 25% random moves: wide, on-policy and cargo-carrying states.
    """
    from uavlds.env import VectorEnv
    from uavlds.heuristic import HeuristicPolicy

    rng = np.random.default_rng(seed)
    env = VectorEnv(n_envs, config=cfg, seed=seed)
    planner = HeuristicPolicy(env.world)
    obs = env.reset()
    out = np.empty((steps, *obs.shape), np.float32)
    group = np.arange(n_envs) % 3  # 0 random, 1 actor, 2 planner
    for t in range(steps):
        out[t] = obs
        with torch.no_grad():
            greedy = actor(torch.from_numpy(obs)).argmax(dim=-1).numpy()
        chosen = np.where(group[:, None] == 1, greedy, planner.act(obs))
        explore = (group[:, None] == 0) | (rng.random(obs.shape[:2]) < 0.25)
        actions = np.where(explore, rng.integers(0, N_ACTIONS, size=obs.shape[:2]), chosen)
        obs, *_ = env.step(actions)
    return out.reshape(-1, obs.shape[-1])


def observation_box(rollout: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-feature (low, high) (D,) float32: the rollouts' range, widened by a quarter on each side.

    The widening (at least 1 for features constant in the rollouts, such as the slots of
    cargo never seen) covers states a short rollout does not reach.
    """
    low, high = rollout.min(axis=0), rollout.max(axis=0)
    margin = np.maximum(0.25 * (high - low), 1.0)
    return (low - margin).astype(np.float32), (high + margin).astype(np.float32)


def edge_observations(low: np.ndarray, high: np.ndarray, base: np.ndarray, *, seed: int = 0) -> np.ndarray:
    """Observations at and inside the edges of the box [low, high] (D,): (4 + 2D + 1536, D).

    The two extreme corners, the centre and zeros; each feature alone at its low and its high
    end (the others from random ``base`` (M, D) rows); 512 random corners; 1024 uniform samples.
    """
    rng = np.random.default_rng(seed)
    d = len(low)
    rows = [low[None], high[None], ((low + high) / 2)[None], np.zeros((1, d))]
    for bound in (low, high):
        single = base[rng.integers(0, len(base), d)].copy()
        single[np.arange(d), np.arange(d)] = bound
        rows.append(single)
    rows.append(np.where(rng.random((512, d)) < 0.5, low, high))
    rows.append(rng.uniform(low, high, size=(1024, d)))
    return np.concatenate(rows).astype(np.float32)


def parity_set(actor: nn.Module, cfg: WorldConfig, *, seed: int = 0) -> dict[str, np.ndarray]:
    """The parity observations by source: ``rollout`` and ``edges`` (each (M, D) float32)."""
    rollout = rollout_observations(actor, cfg, seed=seed)
    low, high = observation_box(rollout)
    return {"rollout": rollout, "edges": edge_observations(low, high, rollout, seed=seed)}


def code_revision() -> str:
    """``git describe`` of this checkout (``-dirty`` when it has local changes), or "unknown"."""
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty", "--abbrev=12"],
            cwd=Path(__file__).parent,
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip()


def _prepare_out(out: Path, force: bool) -> None:
    if out.exists() and not force:
        raise ExportError(f"{out}: already exists; pass --force to replace it")
    if out.exists() and not (out / MANIFEST).is_file():
        raise ExportError(f"{out}: exists and is not a bundle; refusing to replace it")
    out.parent.mkdir(parents=True, exist_ok=True)


def _move_into_place(tmp: Path, out: Path) -> None:
    """Replace ``out`` by ``tmp`` (a directory); the old bundle is removed only after the move."""
    old = None
    if out.exists():
        old = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.old-"))
        os.replace(out, old / out.name)
    os.replace(tmp, out)
    if old is not None:
        shutil.rmtree(old)


def _export_models(
    actor: nn.Module, n_agents: int, obs_size: int, variants: tuple[str, ...], obs: np.ndarray, tmp: Path
) -> tuple[list[dict[str, Any]], dict[str, list[Parity]]]:
    """Write every agent's fp32 model (refusing on failed parity) and the variants tried.

    Returns the manifest's ``agents`` entries and each variant's per-agent parity.
    """
    agents, results = [], {v: [] for v in ("fp32", *variants)}
    for i in tqdm(range(n_agents), desc="export", unit="agent", disable=None):
        module = actor.agent(i).eval()
        models = {"fp32": f"agent_{i}.onnx"}
        export_onnx(module, tmp / models["fp32"], obs_size)
        fp32 = parity_check(module, tmp / models["fp32"], obs)
        if fp32.greedy_agreement < 1.0 or not fp32.logits_within_tolerance:
            raise ParityError(
                f"agent {i}: ONNX Runtime differs from torch on the parity set (greedy agreement "
                f"{fp32.greedy_agreement:.6f}, max |logit diff| {fp32.max_abs_logit_diff:.3g}, "
                f"tolerance {LOGIT_ATOL} + {LOGIT_RTOL}*|logit|); no bundle written"
            )
        results["fp32"].append(fp32)
        for variant in variants:
            models[variant] = f"agent_{i}.{variant}.onnx"
            VARIANT_WRITERS[variant](tmp / models["fp32"], tmp / models[variant])
            results[variant].append(parity_check(module, tmp / models[variant], obs))
        agents.append({"index": i, "models": models})
    return agents, results


def _gate_variants(
    agents: list[dict[str, Any]], results: dict[str, list[Parity]], tmp: Path
) -> dict[str, dict[str, Any]]:
    """Keep a variant only if every agent's agrees on MIN_VARIANT_AGREEMENT; delete the others' files."""
    summary = {}
    for variant, per_agent in results.items():
        worst = min(p.greedy_agreement for p in per_agent)
        kept = variant == "fp32" or worst >= MIN_VARIANT_AGREEMENT
        summary[variant] = {
            "kept": kept,
            "min_greedy_agreement": worst,
            "max_abs_logit_diff": max(p.max_abs_logit_diff for p in per_agent),
            "per_agent": [asdict(p) for p in per_agent],
        }
        if not kept:
            log.warning(
                "dropping the %s variant: greedy agreement %.4f < %s", variant, worst, MIN_VARIANT_AGREEMENT
            )
            for entry in agents:
                (tmp / entry["models"].pop(variant)).unlink()
    return summary


def _file_entries(agents: list[dict[str, Any]], tmp: Path) -> dict[str, dict[str, Any]]:
    files = {}
    for entry in agents:
        for variant, name in entry["models"].items():
            path = tmp / name
            files[name] = {
                "sha256": sha256_file(path),
                "bytes": path.stat().st_size,
                "variant": variant,
                "agent": entry["index"],
            }
    return files


def export_bundle(
    actor: nn.Module,
    meta: dict[str, Any],
    out: str | Path,
    *,
    variants: tuple[str, ...] = (),
    force: bool = False,
    training: dict[str, Any] | None = None,
    seed: int = 0,
    parity_obs: dict[str, np.ndarray] | None = None,
    action_selection: str = "greedy",
    sign_key: bytes | None = None,
) -> dict[str, Any]:
    """Export ``actor`` (with ``.agent(i)`` modules) and its checkpoint ``meta`` as a bundle at ``out``.

    Args:
        actor: fleet actor; ``actor.agent(i)`` maps (B, D) -> (B, 7) logits for agent i.
        meta: checkpoint metadata (``uavlds.learn.checkpoint.make_meta``): ``algo``, ``seed``,
            ``steps``, ``world`` (world config dict), ``code_revision``, ``layout_hash``.
        out: the bundle directory to write.
        variants: extra variants to try, from "fp16", "int8".
        force: replace an existing bundle at ``out``.
        training: extra facts on how the policy was trained (recorded under "training").
        seed: seed of the parity rollouts.
        parity_obs: the parity set by source (default: :func:`parity_set` in the checkpoint's world).
        action_selection: "greedy" (fly the most likely move) or "sample" (draw from the
            policy, seeded); recorded in the manifest, followed by ``Bundle.act`` and flightlink.
        sign_key: a bundle key (``policy_export.bundle.read_key``): the manifest is signed with it.

    Returns:
        The manifest written. Raises :class:`ParityError` (nothing written) when fp32 parity fails.
    """
    out = Path(out)
    if action_selection not in ACTION_SELECTIONS:
        raise ExportError(
            f"action_selection: {action_selection!r} (choose from {', '.join(ACTION_SELECTIONS)})"
        )
    unknown = sorted(set(variants) - set(VARIANT_WRITERS))
    if unknown:
        raise ExportError(f"variants: unknown {unknown} (choose from {sorted(VARIANT_WRITERS)})")
    for key in ("algo", "seed", "steps", "world", "layout_hash"):
        if key not in meta:
            raise ExportError(f"checkpoint metadata has no {key!r}; re-save the checkpoint with uavlds train")
    cfg = config_from_dict(meta["world"])
    layout = ObservationLayout(cfg.n_uavs)
    if meta["layout_hash"] != layout.hash:
        raise ExportError(
            f"the checkpoint was trained on observation layout {meta['layout_hash'][:12]}…, this uavlds "
            f"builds {layout.hash[:12]}…; retrain with this code"
        )
    _prepare_out(out, force)
    actor = actor.eval()
    if parity_obs is None:
        parity_obs = parity_set(actor, cfg, seed=seed)
    obs = np.concatenate(list(parity_obs.values()))

    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.tmp-"))
    try:
        agents, results = _export_models(actor, cfg.n_uavs, layout.size, variants, obs, tmp)
        summary = _gate_variants(agents, results, tmp)
        manifest = {
            "format_version": FORMAT_VERSION,
            "kind": "uavlds-policy-bundle",
            "created_utc": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
            "algorithm": meta["algo"],
            "seed": meta["seed"],
            "training_steps": meta["steps"],
            "code_revision": meta.get("code_revision", "unknown"),
            "export_code_revision": code_revision(),
            "training": {**{k: v for k, v in meta.items() if k != "world"}, **(training or {})},
            "layout": layout.to_dict(),
            "world": config_to_dict(cfg),
            "unit_m": cfg.unit_m,
            "action_selection": action_selection,
            "opset": EXPORT_OPSET,
            "io": io_spec(layout.size),
            "exporter": {"torch": torch.__version__, "onnxruntime": ort.__version__, "dynamo": True},
            "agents": agents,
            "variants": summary,
            "parity": {
                "n_observations": len(obs),
                "sources": {name: len(v) for name, v in parity_obs.items()},
                "seed": seed,
                "logit_atol": LOGIT_ATOL,
                "logit_rtol": LOGIT_RTOL,
                "min_variant_greedy_agreement": MIN_VARIANT_AGREEMENT,
            },
            "files": _file_entries(agents, tmp),
        }
        write_manifest(tmp, manifest, sign_key)
        verify_bundle(tmp, sign_key)  # the loader accepts what we wrote
        tmp.chmod(0o755)  # mkdtemp makes it private; a bundle is meant to be read by others
        _move_into_place(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    log.info("wrote bundle %s (%s)", out, ", ".join(v for v, s in summary.items() if s["kept"]))
    return manifest


def export_checkpoint(
    checkpoint: str | Path, out: str | Path, *, training: dict[str, Any] | None = None, **kwargs: Any
) -> dict[str, Any]:
    """Export a training checkpoint (run directory or file); see :func:`export_bundle`.

    The actor comes from ``uavlds.learn.checkpoint.load_actor``; the run's full config
    (schedule, hyper-parameters, world) goes into the manifest's "training" entry.
    """
    from uavlds.learn.checkpoint import load_actor, load_checkpoint

    actor, meta = load_actor(checkpoint)
    run_config = load_checkpoint(checkpoint).get("run_config")
    return export_bundle(actor, meta, out, training={"run_config": run_config, **(training or {})}, **kwargs)
