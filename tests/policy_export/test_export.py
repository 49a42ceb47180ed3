"""Export: ONNX files, parity with torch (rollouts, edges, random), variants, atomic writes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch
from pe_helpers import SMALL, random_obs, untrained
from torch import nn

from policy_export import export as export_mod
from policy_export.bundle import load_bundle, sha256_file
from policy_export.export import (
    LOGIT_ATOL,
    LOGIT_RTOL,
    MIN_VARIANT_AGREEMENT,
    ExportError,
    ParityError,
    export_bundle,
    rollout_observations,
)
from uavlds.config import WorldConfig, config_to_dict
from uavlds.layout import ObservationLayout


def _assert_parity(actor: nn.Module, bundle_dir: Path, obs: np.ndarray) -> None:
    bundle = load_bundle(bundle_dir)
    for i in range(bundle.n_agents):
        with torch.no_grad():
            ref = actor.agent(i)(torch.from_numpy(obs)).numpy()
        logits = bundle.agent(i).logits(obs)
        np.testing.assert_allclose(logits, ref, rtol=LOGIT_RTOL, atol=LOGIT_ATOL)
        np.testing.assert_array_equal(bundle.agent(i).act(obs), ref.argmax(axis=1))


def test_parity_on_fresh_rollouts(small_actor, small_bundle_master: Path) -> None:
    obs = rollout_observations(small_actor, SMALL, n_envs=4, steps=100, seed=123)
    assert obs.shape == (4 * 100 * 2, ObservationLayout(2).size)
    _assert_parity(small_actor, small_bundle_master, obs)


def test_parity_on_random_observations(small_actor, small_bundle_master: Path) -> None:
    _assert_parity(small_actor, small_bundle_master, random_obs(2, 3000, seed=7)["random"])


def test_the_fusion_actor_with_its_skip_exports_with_parity(tmp_path: Path) -> None:
    actor, meta = untrained(tmp_path, fusion_skip=True)
    assert actor.skip
    export_bundle(actor, meta, tmp_path / "skip", variants=())
    _assert_parity(actor, tmp_path / "skip", random_obs(SMALL.n_uavs, n=500)["random"])


def test_manifest_describes_the_bundle(small_bundle_master: Path) -> None:
    m = json.loads((small_bundle_master / "manifest.json").read_text())
    assert m["algorithm"] == "imahac" and m["seed"] == 0 and m["training_steps"] == 0
    assert m["layout"] == ObservationLayout(2).to_dict()
    assert m["world"] == config_to_dict(SMALL) and m["unit_m"] == SMALL.unit_m
    assert m["opset"] == export_mod.EXPORT_OPSET
    assert [o["name"] for o in m["io"]["outputs"]] == ["logits", "action"]
    assert m["parity"]["sources"]["rollout"] >= 2000 and m["parity"]["sources"]["edges"] > 1000
    assert m["variants"]["fp32"]["min_greedy_agreement"] == 1.0
    # Exactly the listed files and the manifest: no external-data files.
    assert {p.name for p in small_bundle_master.iterdir()} == {*m["files"], "manifest.json"}
    for name, entry in m["files"].items():
        assert entry["sha256"] == sha256_file(small_bundle_master / name)
        model = onnx.load(str(small_bundle_master / name), load_external_data=False)
        assert model.graph.input[0].type.tensor_type.shape.dim[0].dim_param  # dynamic batch
        assert not any(t.external_data for t in model.graph.initializer)


def test_variants_are_kept_only_above_the_agreement_threshold(small_bundle_master: Path) -> None:
    m = json.loads((small_bundle_master / "manifest.json").read_text())
    assert set(m["variants"]) == {"fp32", "fp16", "int8"}
    for variant, summary in m["variants"].items():
        assert summary["kept"] == (summary["min_greedy_agreement"] >= MIN_VARIANT_AGREEMENT)
        listed = [a["models"].get(variant) for a in m["agents"]]
        assert all(listed) == summary["kept"] and any(listed) == summary["kept"]
        for name in filter(None, listed):
            assert m["files"][name]["variant"] == variant


@pytest.mark.parametrize("agreement", [MIN_VARIANT_AGREEMENT, 0.99])
def test_variant_gate(tmp_path: Path, agreement: float) -> None:
    """A variant is kept only if every agent's model reaches the threshold; else its files go."""
    agents = [
        {"index": i, "models": {"fp32": f"agent_{i}.onnx", "int8": f"agent_{i}.int8.onnx"}} for i in range(2)
    ]
    for entry in agents:
        for name in entry["models"].values():
            (tmp_path / name).write_bytes(b"model")
    good = export_mod.Parity(1000, 1.0, 0.0, True)
    results = {"fp32": [good, good], "int8": [good, export_mod.Parity(1000, agreement, 0.1, False)]}
    summary = export_mod._gate_variants(agents, results, tmp_path)
    kept = agreement >= MIN_VARIANT_AGREEMENT
    assert summary["fp32"]["kept"] and summary["int8"]["kept"] is kept
    assert summary["int8"]["min_greedy_agreement"] == agreement
    assert (tmp_path / "agent_1.int8.onnx").exists() is kept
    assert ("int8" in agents[0]["models"]) is kept


def test_export_is_deterministic(tmp_path: Path, small_actor, small_meta, small_bundle_master) -> None:
    """Same weights, same bytes: a bundle's hashes identify its policy."""
    again = export_bundle(small_actor, small_meta, tmp_path / "again", parity_obs=random_obs(2, 200))
    master = json.loads((small_bundle_master / "manifest.json").read_text())
    for name, entry in again["files"].items():
        assert entry == master["files"][name]


class _ExportSkew(nn.Module):
    """Eager torch and the exported graph disagree: the logits are reversed outside export."""

    def __init__(self, inner: nn.Module) -> None:
        super().__init__()
        self.inner = inner

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        logits = self.inner(obs)
        return logits if torch.compiler.is_exporting() else logits.flip(-1)


class _SkewedActor(nn.Module):
    def __init__(self, actor: nn.Module) -> None:
        super().__init__()
        self.actor = actor

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.actor(obs)

    def agent(self, i: int) -> nn.Module:
        return _ExportSkew(self.actor.agent(i))


def test_failing_parity_writes_no_bundle(tmp_path: Path, small_actor, small_meta) -> None:
    out = tmp_path / "bundles" / "skewed"
    with pytest.raises(ParityError, match="agent 0: ONNX Runtime differs from torch"):
        export_bundle(_SkewedActor(small_actor), small_meta, out, parity_obs=random_obs(2, 300))
    assert not out.exists()
    assert list(out.parent.iterdir()) == []  # no temporary directory left behind


def test_failing_parity_keeps_the_existing_bundle(tmp_path: Path, small_actor, small_meta) -> None:
    out = tmp_path / "b"
    first = export_bundle(small_actor, small_meta, out, parity_obs=random_obs(2, 300))
    with pytest.raises(ParityError):
        export_bundle(_SkewedActor(small_actor), small_meta, out, force=True, parity_obs=random_obs(2, 300))
    assert load_bundle(out).manifest == first
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b"]


def test_force_replaces_an_existing_bundle(tmp_path: Path, small_actor, small_meta) -> None:
    out = tmp_path / "bundles" / "b"
    first = export_bundle(small_actor, small_meta, out, parity_obs=random_obs(2, 300))
    with pytest.raises(ExportError, match="already exists; pass --force"):
        export_bundle(small_actor, small_meta, out, parity_obs=random_obs(2, 300))
    other, other_meta = untrained(tmp_path / "ckpt", seed=3)
    second = export_bundle(
        other,
        other_meta,
        out,
        force=True,
        parity_obs=random_obs(2, 300),
        training={"note": "second"},
    )
    assert load_bundle(out).manifest == second and second["training"]["note"] == "second"
    for name in ("agent_0.onnx", "agent_1.onnx"):  # other weights, other hashes
        assert second["files"][name]["sha256"] != first["files"][name]["sha256"]
    assert sorted(p.name for p in out.parent.iterdir()) == ["b"]


def test_refuses_a_directory_that_is_not_a_bundle(tmp_path: Path, small_actor, small_meta) -> None:
    (tmp_path / "precious").mkdir()
    (tmp_path / "precious" / "data.txt").write_text("keep me")
    with pytest.raises(ExportError, match="not a bundle"):
        export_bundle(small_actor, small_meta, tmp_path / "precious", force=True)
    assert (tmp_path / "precious" / "data.txt").read_text() == "keep me"


def test_refuses_a_checkpoint_from_another_layout(tmp_path: Path, small_actor, small_meta) -> None:
    meta = small_meta | {"layout_hash": "f" * 64}
    with pytest.raises(ExportError, match="trained on observation layout ffffffffffff"):
        export_bundle(small_actor, meta, tmp_path / "b")
    meta = dict(small_meta)
    del meta["steps"]
    with pytest.raises(ExportError, match="no 'steps'"):
        export_bundle(small_actor, meta, tmp_path / "b")
    with pytest.raises(ExportError, match="unknown \\['bf16'\\]"):
        export_bundle(small_actor, small_meta, tmp_path / "b", variants=("bf16",))
    assert not (tmp_path / "b").exists()


def test_rollouts_use_the_bundle_world(small_actor) -> None:
    """The parity rollouts fly in the checkpoint's world: a different map gives other positions."""
    wide = WorldConfig(n_uavs=2, map_size=31, spawn_xy_u=12.0)
    obs = rollout_observations(small_actor, wide, n_envs=4, steps=30)
    ins_x = obs[:, ObservationLayout(2).slices["ins_pos"]][:, 0]
    assert np.abs(ins_x).max() > SMALL.half_extent_u


def test_bundle_matches_the_fleet_actor(small_actor, small_bundle_master: Path) -> None:
    """Each agent's exported slice acts as the stacked fleet actor used in training and eval."""
    from uavlds.env import VectorEnv

    bundle = load_bundle(small_bundle_master)
    env = VectorEnv(4, config=SMALL, seed=5)
    obs, rng = env.reset(), np.random.default_rng(5)
    for _ in range(60):
        with torch.no_grad():
            expected = small_actor(torch.from_numpy(obs)).argmax(dim=-1).numpy()
        np.testing.assert_array_equal(bundle.act(obs), expected)
        obs, *_ = env.step(rng.integers(0, 7, size=(4, 2)))
