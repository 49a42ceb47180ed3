"""The manifest's own hash, its consistency checks, every model run, signatures, and rehash."""

from __future__ import annotations

import contextlib
import json
from pathlib import Path

import onnx
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from policy_export.bundle import (
    BundleError,
    check_models,
    load_bundle,
    read_key,
    read_manifest,
    rehash_bundle,
    sha256_file,
    verify_bundle,
    write_manifest,
)
from policy_export.export import export_bundle
from uavlds.cli import main

KEY_HEX = "3f" * 32


def _raw_edit(bundle: Path, edit) -> None:
    """Change the manifest as a text editor would: its recorded hash stays as it was."""
    path = bundle / "manifest.json"
    m = json.loads(path.read_text())
    edit(m)
    path.write_text(json.dumps(m, indent=2))


def _hashed_edit(bundle: Path, edit) -> None:
    """Change the manifest and re-hash it, as someone with write access (no key) can."""
    path = bundle / "manifest.json"
    m = json.loads(path.read_text())
    edit(m)
    signature = m.get("signature")
    write_manifest(bundle, m)
    if signature is not None:  # keep the old signature: it no longer matches
        m["signature"] = signature
        path.write_text(json.dumps(m, indent=2))


def _set(path: str, value):
    def edit(m):
        *parents, last = path.split(".")
        for p in parents:
            m = m[p]
        m[last] = value

    return edit


def _io_shape(m):
    m["io"]["inputs"][0]["shape"] = ["batch", 64]


def _other_agents_file(m):
    m["agents"][1]["models"]["fp32"] = "agent_0.onnx"


def _swap_actions(m):
    """The action table: "forward" (+x) and "backward" (-x) trade directions."""
    a = m["layout"]["actions"]
    a[1]["direction_enu"], a[2]["direction_enu"] = a[2]["direction_enu"], a[1]["direction_enu"]


def _obs_field(m):
    """The observation layout: the peers' slice starts one float later."""
    [peers] = [f for f in m["layout"]["fields"] if f["name"] == "peers"]
    peers["start"] += 1


@pytest.mark.parametrize(
    "edit",
    [
        _set("world.map_size", 25),
        _set("layout.size", 64),
        _io_shape,
        _set("training.note", "x"),
        _swap_actions,
        _obs_field,
    ],
    ids=["world", "layout", "io", "note", "actions", "obs-fields"],
)
def test_any_manifest_edit_fails_verify_and_load(small_bundle: Path, edit, capsys) -> None:
    """Issue 25 item 2: edited manifests passed verify and flew; the manifest hash refuses them."""
    _raw_edit(small_bundle, edit)
    assert main(["bundle", "verify", str(small_bundle)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "manifest_sha256 mismatch" in err
    with pytest.raises(BundleError, match="manifest_sha256 mismatch"):
        load_bundle(small_bundle)


def test_key_order_and_indentation_do_not_change_the_hash(small_bundle: Path) -> None:
    path = small_bundle / "manifest.json"
    m = json.loads(path.read_text())
    path.write_text(json.dumps(dict(reversed(list(m.items())))))  # other order, one line
    assert read_manifest(small_bundle)["manifest_sha256"] == m["manifest_sha256"]


def test_a_lone_surrogate_in_a_note_hashes(small_bundle: Path) -> None:
    """JSON may spell an unpaired surrogate; hashing it is not a UnicodeEncodeError."""
    _hashed_edit(small_bundle, _set("training.note", "\ud800"))
    assert read_manifest(small_bundle)["training"]["note"] == "\ud800"


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (_set("layout.size", 64), r"layout.size = 64, but layout"),
        (_set("training.layout_hash", "0" * 64), "training.layout_hash"),
        (_set("training.obs_dim", 84), "training.obs_dim = 84"),
        (_io_shape, "io = "),
        (_set("world.map_size", 8), "world.map_size: must be odd"),
        (_set("world.n_uav", 2), "world.n_uav: unknown field"),
        (_set("world.n_uavs", 3), "world.n_uavs = 3"),
        (_set("unit_m", 3.0), "unit_m = 3.0"),
        (_other_agents_file, r"files\['agent_0.onnx'\] says agent 0 variant 'fp32', agents\[1\]"),
        (_swap_actions, r"layout.actions = .*, but layout"),
        (_obs_field, r"layout.fields = .*, but layout"),
    ],
)
def test_a_rehashed_but_inconsistent_manifest_is_refused(small_bundle: Path, edit, message: str) -> None:
    """Issue 22 item 10: training.layout_hash / obs_dim that disagree with layout passed."""
    _hashed_edit(small_bundle, edit)
    with pytest.raises(BundleError, match=message):
        read_manifest(small_bundle)


def test_a_manifest_without_its_hash_says_how_to_fix_it(small_bundle: Path, capsys) -> None:
    _raw_edit(small_bundle, lambda m: m.pop("manifest_sha256"))
    assert main(["bundle", "verify", str(small_bundle)]) == 2
    assert f"uavlds bundle rehash {small_bundle}" in capsys.readouterr().err
    assert main(["bundle", "rehash", str(small_bundle)]) == 0
    assert main(["bundle", "verify", str(small_bundle)]) == 0


def test_rehash_still_checks_the_files_and_the_models(small_bundle: Path) -> None:
    _raw_edit(small_bundle, lambda m: m.pop("manifest_sha256"))
    with open(small_bundle / "agent_1.onnx", "ab") as f:
        f.write(b"\0")
    with pytest.raises(BundleError, match=r"agent_1\.onnx: sha256 mismatch"):
        rehash_bundle(small_bundle)
    assert "manifest_sha256" not in json.loads((small_bundle / "manifest.json").read_text())


def _argmin_model(bundle: Path, name: str) -> None:
    """Make ``name``'s action output the argmin of its logits, and record its new sha256."""
    model = onnx.load(str(bundle / name))
    [node] = [n for n in model.graph.node if n.op_type == "ArgMax"]
    node.op_type = "ArgMin"
    onnx.save(model, str(bundle / name))

    def edit(m):
        m["files"][name]["sha256"] = sha256_file(bundle / name)

    _hashed_edit(bundle, edit)


def test_every_model_of_every_agent_and_variant_is_run(small_bundle: Path, capsys) -> None:
    """A consistent bundle whose agent-1 fp16 model is wrong loads lazily, but verify (and so
    flightlink, tests/flightlink/test_bundle_integrity.py) refuses it."""
    _argmin_model(small_bundle, "agent_1.fp16.onnx")
    load_bundle(small_bundle).agent(0)  # the lazy loader makes only the sessions asked for
    with pytest.raises(BundleError, match=r"agent_1\.fp16\.onnx: its action output is not the argmax"):
        verify_bundle(small_bundle)
    with pytest.raises(BundleError, match="not the argmax"):
        rehash_bundle(small_bundle)
    assert main(["bundle", "verify", str(small_bundle)]) == 2
    assert "agent_1.fp16.onnx" in capsys.readouterr().err


def test_signed_bundle_verifies_with_its_key_only(
    small_actor, small_meta, small_bundle, tmp_path, capsys
) -> None:
    key_file = tmp_path / "bundle.key"
    key_file.write_text(KEY_HEX + "\n")
    other = tmp_path / "other.key"
    other.write_text("a passphrase of some length\n")
    out = tmp_path / "signed"
    export_bundle(small_actor, small_meta, out, sign_key=read_key(key_file), parity_obs=_parity(small_bundle))
    assert main(["bundle", "verify", str(out), "--key", str(key_file)]) == 0
    assert "signature verified" in capsys.readouterr().out
    assert main(["bundle", "verify", str(out)]) == 0  # without a key: the hash, not the signature
    assert "signed (not checked: no --key)" in capsys.readouterr().out
    assert main(["bundle", "verify", str(out), "--key", str(other)]) == 2
    assert "signature does not match" in capsys.readouterr().err
    # Someone with write access but no key changes the world and re-hashes:
    _hashed_edit(out, _set("world.map_size", 25))
    assert load_bundle(out).manifest["world"]["map_size"] == 25  # the hash alone cannot tell
    with pytest.raises(BundleError, match="signature does not match"):
        load_bundle(out, key=read_key(key_file))
    # ... or drops the signature: a loader with the key refuses an unsigned bundle.
    _hashed_edit(out, lambda m: m.pop("signature"))
    with pytest.raises(BundleError, match="not signed"):
        verify_bundle(out, read_key(key_file))
    # Signing an existing bundle: rehash --key.
    assert main(["bundle", "rehash", str(small_bundle), "--key", str(key_file)]) == 0
    assert main(["bundle", "verify", str(small_bundle), "--key", str(key_file)]) == 0
    capsys.readouterr()
    assert main(["bundle", "verify", str(small_bundle), "--key", str(tmp_path / "none.key")]) == 2
    assert "cannot read the bundle key" in capsys.readouterr().err


def _parity(bundle: Path) -> dict:
    """A small parity set (the export's own is 13k observations: slower than this test needs)."""
    import numpy as np

    size = read_manifest(bundle)["layout"]["size"]
    return {"random": np.random.default_rng(0).uniform(-8, 8, (300, size)).astype(np.float32)}


def test_key_files_read_hex_or_a_passphrase(tmp_path: Path) -> None:
    (tmp_path / "hex").write_text(f"  {KEY_HEX}\n")
    assert read_key(tmp_path / "hex") == bytes.fromhex(KEY_HEX)
    (tmp_path / "pass").write_text("correct horse battery staple\n")
    assert len(read_key(tmp_path / "pass")) == 32 and read_key(tmp_path / "pass") != read_key(
        tmp_path / "hex"
    )
    (tmp_path / "empty").write_text("\n")
    with pytest.raises(BundleError, match="empty"):
        read_key(tmp_path / "empty")


def test_the_shipped_bundles_pass_every_check() -> None:
    """bundles/*: re-hashed under these rules, every model runs (no retraining needed)."""
    roots = sorted(
        p for p in (Path(__file__).parents[2] / "bundles").iterdir() if (p / "manifest.json").is_file()
    )
    assert len(roots) >= 2
    for root in roots:
        check_models(root, read_manifest(root))


def test_info_names_actions_as_the_docs_do(small_bundle: Path, capsys) -> None:
    assert main(["bundle", "info", str(small_bundle)]) == 0
    out = capsys.readouterr().out
    assert "0 stay, 1 +x forward, 2 −x backward, 3 +y left, 4 −y right, 5 +z up, 6 −z down" in out
    assert "manifest    sha256 " in out and "unsigned" in out


def _leaves(value, path=()):
    """Every (path, value) of a JSON document, containers included."""
    yield path, value
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for key, child in items:
        yield from _leaves(child, (*path, key))


JSON = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**70), 2**70) | st.floats() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=8), inner, max_size=3),
    max_leaves=6,
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_any_rehashed_manifest_loads_or_is_one_bundle_error(small_bundle_master, small_bundle, data) -> None:
    """A manifest is outside input: any value anywhere (re-hashed, so the content checks see
    it) gives a manifest that loads or a BundleError, never another exception."""
    original = json.loads((small_bundle_master / "manifest.json").read_text())
    paths = [p for p, _ in _leaves(original) if p and p[0] != "manifest_sha256"]
    path = data.draw(st.sampled_from(paths))
    m = json.loads(json.dumps(original))
    target = m
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = data.draw(JSON)
    write_manifest(small_bundle, m)
    with contextlib.suppress(BundleError):
        read_manifest(small_bundle)
