"""The torch-free loader: every check of load_bundle, and act() on real ONNX Runtime sessions."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest

from policy_export.bundle import (
    FORMAT_VERSION,
    MAX_OPSET,
    BundleError,
    load_bundle,
    model_opsets,
    read_manifest,
    sha256_file,
    write_manifest,
)
from uavlds.layout import N_ACTIONS, ObservationLayout


def _edit_manifest(bundle: Path, edit) -> None:
    """Change the manifest and record its new hash (a consistent but altered bundle)."""
    path = bundle / "manifest.json"
    manifest = json.loads(path.read_text())
    edit(manifest)
    write_manifest(bundle, manifest)


def _rehash(bundle: Path, name: str) -> None:
    """Record ``name``'s current sha256 in the manifest (a consistent but altered bundle)."""

    def edit(m):
        m["files"][name]["sha256"] = sha256_file(bundle / name)

    _edit_manifest(bundle, edit)


def test_no_torch_or_onnx_on_import() -> None:
    code = (
        "import sys, policy_export.bundle, policy_export.bench\n"
        "print(sorted(m for m in ('torch', 'onnx') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_loads_and_reports_layout(small_bundle: Path) -> None:
    bundle = load_bundle(small_bundle)
    assert bundle.n_agents == 2
    assert bundle.layout == ObservationLayout(2)
    assert bundle.manifest["layout"]["hash"] == ObservationLayout(2).hash
    assert bundle.manifest["format_version"] == FORMAT_VERSION


def test_act_batch_equals_row_by_row(small_bundle: Path) -> None:
    policy = load_bundle(small_bundle).agent(1)
    obs = np.random.default_rng(1).uniform(-8, 8, (300, policy.obs_size)).astype(np.float32)
    batch = policy.act(obs)
    rows = np.concatenate([policy.act(obs[k : k + 1]) for k in range(len(obs))])
    assert batch.dtype == np.int64 and batch.shape == (300,)
    np.testing.assert_array_equal(batch, rows)
    np.testing.assert_array_equal(batch, policy.logits(obs).argmax(axis=1))
    logits, actions = policy.infer(obs)
    rows = [policy.infer(obs[k : k + 1]) for k in range(len(obs))]
    np.testing.assert_array_equal(np.concatenate([r[1] for r in rows]), actions)
    np.testing.assert_allclose(np.concatenate([r[0] for r in rows]), logits, rtol=1e-6, atol=1e-6)
    assert len(set(batch.tolist())) > 1  # a constant policy would make this test vacuous


def test_single_observation_result_is_not_aliased(small_bundle: Path) -> None:
    policy = load_bundle(small_bundle).agent(0)
    obs = np.random.default_rng(2).uniform(-8, 8, (50, policy.obs_size)).astype(np.float32)
    first = [policy.act(obs[k : k + 1]) for k in range(len(obs))]
    np.testing.assert_array_equal(np.concatenate(first), policy.act(obs))
    logits = [policy.logits(obs[k : k + 1]) for k in range(len(obs))]
    np.testing.assert_allclose(np.concatenate(logits), policy.logits(obs), rtol=1e-6, atol=1e-6)


def test_fleet_act_runs_each_agents_model_on_its_column(small_bundle: Path) -> None:
    bundle = load_bundle(small_bundle)
    obs = np.random.default_rng(3).uniform(-8, 8, (40, 2, bundle.layout.size)).astype(np.float32)
    actions = bundle.act(obs)
    assert actions.shape == (40, 2)
    for i in range(2):
        np.testing.assert_array_equal(actions[:, i], bundle.agent(i).act(obs[:, i]))
    assert not np.array_equal(actions[:, 0], bundle.agent(1).act(obs[:, 0]))  # the models differ


def test_a_sampling_bundle_draws_from_the_policy_seeded(small_bundle: Path) -> None:
    """action_selection 'sample': Bundle.act draws each move from softmax(logits) (frequencies
    within 4 standard errors), the same draws for the same seed; a greedy bundle's act is the argmax."""
    assert load_bundle(small_bundle).action_selection == "greedy"
    _edit_manifest(small_bundle, lambda m: m.update(action_selection="sample"))
    bundle = load_bundle(small_bundle, sample_seed=7)
    one = np.random.default_rng(1).uniform(-8, 8, (1, 1, bundle.layout.size)).astype(np.float32)
    obs = np.repeat(np.repeat(one, 4000, axis=0), 2, axis=1)
    actions = bundle.act(obs)
    for i in range(2):
        logits = bundle.agent(i).logits(one[:, 0]).astype(np.float64)[0]
        p = np.exp(logits - logits.max())
        p /= p.sum()
        freq = np.bincount(actions[:, i], minlength=N_ACTIONS) / len(obs)
        assert np.all(np.abs(freq - p) < 4 * np.sqrt(p * (1 - p) / len(obs)) + 1e-3), (freq, p)
    np.testing.assert_array_equal(load_bundle(small_bundle, sample_seed=7).act(obs), actions)
    assert not np.array_equal(load_bundle(small_bundle, sample_seed=8).act(obs), actions)


def test_bad_observation_shape_is_a_clear_error(small_bundle: Path) -> None:
    bundle = load_bundle(small_bundle)
    with pytest.raises(ValueError, match=r"expected shape \(n, 63\)"):
        bundle.agent(0).act(np.zeros((3, 84), np.float32))
    with pytest.raises(ValueError, match=r"expected shape \(E, 2, 63\)"):
        bundle.act(np.zeros((3, 63), np.float32))
    with pytest.raises(BundleError, match="no agent 2"):
        bundle.agent(2)


def test_threads_and_variants(small_bundle: Path) -> None:
    manifest = read_manifest(small_bundle)
    obs = np.random.default_rng(4).uniform(-8, 8, (500, 2, 63)).astype(np.float32)
    ref = load_bundle(small_bundle, threads=2).act(obs)
    np.testing.assert_array_equal(load_bundle(small_bundle).act(obs), ref)
    for variant, summary in manifest["variants"].items():
        if summary["kept"]:
            agree = np.mean(load_bundle(small_bundle, variant=variant).act(obs) == ref)
            assert agree > 0.98, variant
        else:
            with pytest.raises(BundleError, match=f"no '{variant}' variant"):
                load_bundle(small_bundle, variant=variant)
    with pytest.raises(BundleError, match="threads"):
        load_bundle(small_bundle, threads=0)


def test_model_opsets_reads_the_protobuf_like_onnx(small_bundle: Path) -> None:
    for name in read_manifest(small_bundle)["files"]:
        expected = {o.domain: o.version for o in onnx.load(str(small_bundle / name)).opset_import}
        assert model_opsets(small_bundle / name) == expected


def test_tampered_file(small_bundle: Path) -> None:
    path = small_bundle / "agent_1.onnx"
    blob = bytearray(path.read_bytes())
    blob[-10] ^= 0xFF
    path.write_bytes(bytes(blob))
    with pytest.raises(BundleError, match=r"agent_1\.onnx: sha256 mismatch"):
        load_bundle(small_bundle)


def test_missing_file(small_bundle: Path) -> None:
    (small_bundle / "agent_0.onnx").unlink()
    with pytest.raises(BundleError, match=r"agent_0\.onnx: missing file"):
        load_bundle(small_bundle)


def test_missing_manifest_and_directory(small_bundle: Path, tmp_path: Path) -> None:
    (small_bundle / "manifest.json").unlink()
    with pytest.raises(BundleError, match="not a bundle"):
        load_bundle(small_bundle)
    with pytest.raises(BundleError, match="no such bundle directory"):
        load_bundle(tmp_path / "nowhere")


def test_layout_mismatch(small_bundle: Path) -> None:
    _edit_manifest(small_bundle, lambda m: m["layout"].update(hash="0" * 64))
    with pytest.raises(BundleError, match="observation layout mismatch"):
        load_bundle(small_bundle)


def test_newer_format(small_bundle: Path) -> None:
    _edit_manifest(small_bundle, lambda m: m.update(format_version=FORMAT_VERSION + 1))
    with pytest.raises(BundleError, match=f"format {FORMAT_VERSION + 1} is newer"):
        load_bundle(small_bundle)


def test_malformed_manifest_json(small_bundle: Path) -> None:
    (small_bundle / "manifest.json").write_text('{"format_version": 1, "files": ')
    with pytest.raises(BundleError, match="malformed manifest JSON"):
        load_bundle(small_bundle)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda m: m.pop("layout"), "missing 'layout'"),
        (lambda m: m.update(format_version="1"), "'format_version' has the wrong type"),
        (lambda m: m["agents"].pop(), "1 agents listed, layout has 2"),
        (lambda m: m["agents"][0]["models"].update(fp32="other.onnx"), "agents\\[0\\].models.fp32"),
        (lambda m: m["files"].update({"../x.onnx": {"sha256": "0"}}), "not a plain name"),
        (lambda m: m.update(action_selection="softmax"), "action_selection 'softmax'"),
    ],
)
def test_malformed_manifest_entries(small_bundle: Path, edit, message: str) -> None:
    _edit_manifest(small_bundle, edit)
    with pytest.raises(BundleError, match=message):
        load_bundle(small_bundle)


def test_opset_outside_supported_range(small_bundle: Path) -> None:
    _edit_manifest(small_bundle, lambda m: m.update(opset=MAX_OPSET + 1))
    with pytest.raises(BundleError, match=f"opset {MAX_OPSET + 1} is outside"):
        load_bundle(small_bundle)


def test_file_opset_differs_from_manifest(small_bundle: Path) -> None:
    path = small_bundle / "agent_0.onnx"
    model = onnx.load(str(path))
    model.opset_import[0].version = 17
    onnx.save(model, str(path))
    _rehash(small_bundle, "agent_0.onnx")
    with pytest.raises(BundleError, match="opset 17 in the file, the manifest says 18"):
        load_bundle(small_bundle)


def test_model_with_wrong_outputs(small_bundle: Path) -> None:
    """A consistent bundle whose model has no greedy output fails when its session is made."""
    path = small_bundle / "agent_1.onnx"
    model = onnx.load(str(path))
    del model.graph.output[1]
    onnx.save(model, str(path))
    _rehash(small_bundle, "agent_1.onnx")
    bundle = load_bundle(small_bundle)
    assert bundle.agent(0).act(np.zeros((1, 63), np.float32)).shape == (1,)
    with pytest.raises(BundleError, match=f"expected outputs logits \\(batch, {N_ACTIONS}\\)"):
        bundle.agent(1)


def test_not_an_onnx_file(small_bundle: Path) -> None:
    (small_bundle / "agent_0.onnx").write_bytes(b"\xff" * 40)
    _rehash(small_bundle, "agent_0.onnx")
    with pytest.raises(BundleError, match="not a valid ONNX file"):
        load_bundle(small_bundle)


def test_hashes_are_stable_across_processes(small_bundle: Path) -> None:
    """The layout hash and file digests do not depend on the process (hash seed, import order)."""
    code = (
        "import sys; from pathlib import Path\n"
        "from policy_export.bundle import sha256_file; from uavlds.layout import ObservationLayout\n"
        "print(ObservationLayout(5).hash, sha256_file(Path(sys.argv[1])))"
    )
    path = small_bundle / "agent_0.onnx"
    seen = set()
    for seed in ("1", "2"):
        env = {**os.environ, "PYTHONHASHSEED": seed}
        out = subprocess.run(
            [sys.executable, "-c", code, str(path)], capture_output=True, text=True, check=True, env=env
        )
        seen.add(tuple(out.stdout.split()))
    expected = read_manifest(small_bundle)["files"]["agent_0.onnx"]["sha256"]
    assert seen == {(ObservationLayout(5).hash, expected)}


def test_a_sampled_checkpoint_and_its_sampling_bundle_draw_the_same_moves(tmp_path: Path) -> None:
    """``uavlds eval --sample --seed S`` on a checkpoint and on its ``export --sample`` bundle
    fly the same moves (both draw through uavlds.layout.sample_moves in the same order)."""
    from policy_export.export import export_bundle
    from uavlds.config import WorldConfig
    from uavlds.learn.checkpoint import load_actor, load_policy, write_untrained_checkpoint

    write_untrained_checkpoint(tmp_path / "ckpt", "maac", WorldConfig(n_uavs=2, max_big=0), seed=3)
    export_bundle(*load_actor(tmp_path / "ckpt"), tmp_path / "b", action_selection="sample")
    obs = np.random.default_rng(2).uniform(-6, 6, (3000, 2, ObservationLayout(2).size)).astype(np.float32)
    from_checkpoint = load_policy(tmp_path / "ckpt", sample_seed=5).act(obs)
    from_bundle = load_bundle(tmp_path / "b", sample_seed=5).act(obs)
    # fp32 ONNX and torch logits differ by rounding: a draw can flip only at a CDF edge.
    assert np.mean(from_checkpoint == from_bundle) > 0.999
    assert np.mean(from_checkpoint == load_policy(tmp_path / "ckpt", sample_seed=6).act(obs)) < 0.9
