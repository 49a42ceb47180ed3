"""flightlink refuses every bundle ``uavlds bundle verify`` refuses, and checks signatures."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import onnx
import pytest
from flhelpers import BIN, free_port

from flightlink.config import load_fleet_config
from flightlink.errors import FlightlinkConfigError
from flightlink.policy import Policy
from policy_export.bundle import BundleError, read_key, rehash_bundle, sha256_file, write_manifest


def _run(bundle: Path, tmp_path: Path, *extra: str) -> subprocess.CompletedProcess:
    """``flightlink run`` for vehicle 0 against a port nothing listens on: a bundle refused
    before any connection exits 2 with one line."""
    return subprocess.run(
        [str(BIN / "flightlink"), "run", "--bundle", str(bundle), "--connect", f"tcp:127.0.0.1:{free_port()}",
         "--vehicle", "0", "--fleet", "x", "--log-dir", str(tmp_path / "logs"), *extra],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip


def test_vehicle_0_refuses_a_bundle_whose_agent_2_model_is_broken(tmp_path: Path, bundle3_copy: Path) -> None:
    """Issue 22 item 10: only the own agent's model was checked, so vehicle 0 flew a bundle
    that verify rejects. Agent 2's action output becomes the argmin, the bundle re-hashed."""
    name = "agent_2.onnx"
    model = onnx.load(str(bundle3_copy / name))
    [node] = [n for n in model.graph.node if n.op_type == "ArgMax"]
    node.op_type = "ArgMin"
    onnx.save(model, str(bundle3_copy / name))
    m = json.loads((bundle3_copy / "manifest.json").read_text())
    m["files"][name]["sha256"] = sha256_file(bundle3_copy / name)
    write_manifest(bundle3_copy, m)
    with pytest.raises(BundleError, match=r"agent_2\.onnx: its action output is not the argmax"):
        Policy(bundle3_copy, 0)
    out = _run(bundle3_copy, tmp_path)
    assert out.returncode == 2 and "agent_2.onnx" in out.stderr and "Traceback" not in out.stderr
    assert out.stderr.count("\n") == 1 and not (tmp_path / "logs").exists()


def _swap_actions(m: dict) -> None:
    a = m["layout"]["actions"]  # "forward" (+x) and "backward" (-x) trade directions
    a[1]["direction_enu"], a[2]["direction_enu"] = a[2]["direction_enu"], a[1]["direction_enu"]


def _map_size(m: dict) -> None:
    m["world"]["map_size"] = 25


def _obs_field(m: dict) -> None:
    next(f for f in m["layout"]["fields"] if f["name"] == "peers")["start"] += 1


@pytest.mark.parametrize(
    ("edit", "rehashed"),
    [(_map_size, None), (_swap_actions, "layout.actions = "), (_obs_field, "layout.fields = ")],
    ids=["world", "actions", "obs-fields"],
)
def test_an_edited_manifest_never_flies(
    tmp_path: Path, bundle3_copy: Path, edit, rehashed: str | None
) -> None:
    """Issue 25 item 2: flightlink took its geofence from an edited world.map_size. Any edit of
    the manifest (the world, the action table, the observation layout) fails its hash: one line,
    exit 2, no log folder. Re-hashed (`uavlds bundle rehash`, an edit meant), a world edit flies
    in the edited world, while an action table or observation layout other than this uavlds's
    is still refused (only a signature keeps out whoever may write the bundle)."""
    path = bundle3_copy / "manifest.json"
    m = json.loads(path.read_text())
    edit(m)
    path.write_text(json.dumps(m, indent=2))
    out = _run(bundle3_copy, tmp_path)
    assert out.returncode == 2 and "manifest_sha256 mismatch" in out.stderr
    assert out.stderr.count("\n") == 1 and "Traceback" not in out.stderr and not (tmp_path / "logs").exists()
    write_manifest(bundle3_copy, m)
    if rehashed is None:
        assert Policy(bundle3_copy, 0).world.map_size == 25
    else:
        with pytest.raises(BundleError, match=rehashed):
            Policy(bundle3_copy, 0)


def test_bundle_key_requires_a_matching_signature(tmp_path: Path, bundle3_copy: Path) -> None:
    key_file, other = tmp_path / "fleet.key", tmp_path / "other.key"
    key_file.write_text("9a" * 32 + "\n")
    other.write_text("another key entirely\n")
    with pytest.raises(BundleError, match="not signed"):
        Policy(bundle3_copy, 1, key_file=key_file)
    rehash_bundle(bundle3_copy, read_key(key_file))  # sign it
    assert Policy(bundle3_copy, 1, key_file=key_file).world.n_uavs == 3
    assert Policy(bundle3_copy, 1).vehicle_id == 1  # without a key the hash still holds
    with pytest.raises(BundleError, match="signature does not match"):
        Policy(bundle3_copy, 1, key_file=other)
    out = _run(bundle3_copy, tmp_path, "--bundle-key", str(other))
    assert out.returncode == 2 and "signature does not match" in out.stderr
    # Changed and re-hashed by someone without the key: refused with it.
    m = json.loads((bundle3_copy / "manifest.json").read_text())
    signature = m["signature"]
    m["world"]["speed_u_per_s"] = 3.0
    write_manifest(bundle3_copy, m)
    m["signature"] = signature
    (bundle3_copy / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(BundleError, match="signature does not match"):
        Policy(bundle3_copy, 1, key_file=key_file)


def test_require_signed_bundle_needs_a_key(tmp_path: Path, bundle3: Path) -> None:
    fleet = tmp_path / "fleet.yaml"
    fleet.write_text("require_signed_bundle: true\n")
    with pytest.raises(FlightlinkConfigError, match="require_signed_bundle: set, but no bundle_key"):
        load_fleet_config(fleet, 0, {})
    cfg = load_fleet_config(fleet, 0, {"bundle_key": "fleet.key"})
    assert cfg.require_signed_bundle and cfg.bundle_key == "fleet.key"
    out = _run(bundle3, tmp_path, "--require-signed-bundle")
    assert out.returncode == 2 and "require_signed_bundle" in out.stderr and "Traceback" not in out.stderr
