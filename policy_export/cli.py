"""``uavlds export``, ``uavlds bundle verify|info`` and ``uavlds bench policy``.

Heavy imports (torch, onnx) stay inside the handlers: ``uavlds bundle ...`` runs without torch.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

from uavlds.cli import Commands, UserError

DEFAULT_BUNDLE = Path(__file__).resolve().parent.parent / "bundles" / "default"
"""The bundle shipped with the project (trained on the default world)."""


def register(commands: Commands) -> None:
    p = commands.add("export", "export a training checkpoint as an ONNX policy bundle", _export)
    p.description = (
        "Export each agent's actor as one ONNX file and write manifest.json (layout hash, world, "
        "sha256 of every file). ONNX Runtime must match torch on ~13k observations (rollouts in the "
        "checkpoint's world and the observation space's edges): the same greedy action everywhere and "
        "logits within 1e-4 + 1e-4*|logit|, or nothing is written. See docs/export.md."
    )
    p.add_argument(
        "--checkpoint", required=True, type=Path, help="run directory of `uavlds train` or its checkpoint.pt"
    )
    p.add_argument("--out", required=True, type=Path, help="bundle directory to write, e.g. bundles/NAME")
    p.add_argument("--fp16", action="store_true", help="also try a float16 variant (kept if greedy agrees)")
    p.add_argument("--int8", action="store_true", help="also try an int8 dynamic-quantised variant (idem)")
    p.add_argument("--force", action="store_true", help="replace an existing bundle at --out")
    p.add_argument("--seed", type=int, default=0, help="seed of the parity rollouts (default 0)")
    p.add_argument("--note", default=None, help="free text on how the policy was trained (manifest)")
    p.add_argument(
        "--sample",
        action="store_true",
        help="the bundle draws its moves from the policy (seeded) instead of flying the most likely "
        "one; evaluation and flightlink follow the manifest",
    )
    p.add_argument(
        "--sign-key",
        type=Path,
        default=None,
        metavar="FILE",
        help="sign the manifest (HMAC-SHA256) with this key file: 64 hex digits or a passphrase",
    )

    bp = commands.add("bundle", "check or describe a policy bundle", lambda _a: bp.print_help() or 2)
    sub = bp.add_subparsers(dest="bundle_command", metavar="ACTION")
    v = sub.add_parser(
        "verify", help="verify the manifest's and files' hashes, format, layout, opset; run every model"
    )
    v.add_argument("dir", type=Path, help="bundle directory")
    v.add_argument("--key", type=Path, metavar="FILE", help="bundle key: the signature must match it")
    v.set_defaults(func=_verify)
    r = sub.add_parser(
        "rehash",
        help="record the manifest's hash (after an edit, or for a bundle exported before hashes) "
        "once every other check passes; --key also signs it",
    )
    r.add_argument("dir", type=Path, help="bundle directory")
    r.add_argument("--key", type=Path, metavar="FILE", help="sign the manifest with this bundle key")
    r.set_defaults(func=_rehash)
    i = sub.add_parser("info", help="print the manifest in human-readable form (verifies it too)")
    i.add_argument("dir", type=Path, help="bundle directory")
    i.add_argument("--json", action="store_true", help="print the raw manifest JSON instead")
    i.set_defaults(func=_info)

    b = commands.add_bench(
        "policy",
        "ONNX Runtime inference latency (torch-free process) and throughput, and torch for comparison",
        _bench,
    )
    b.add_argument("--bundle", type=Path, default=DEFAULT_BUNDLE, help="bundle to run (default: shipped)")
    b.add_argument(
        "--checkpoint",
        type=Path,
        default=None,
        help="torch checkpoint for the comparison (default: the bundle's own if present, else an "
        "untrained one of the same algorithm)",
    )
    b.add_argument("--iters", type=int, default=20000, help="timed single-observation calls (default 20000)")
    b.add_argument("--variant", default="fp32", help="bundle variant to run: fp32, fp16, int8")


def _export(args: argparse.Namespace) -> int:
    from policy_export.export import export_checkpoint

    if not args.checkpoint.exists():
        raise UserError(f"{args.checkpoint}: no such checkpoint")
    variants = tuple(v for v in ("fp16", "int8") if getattr(args, v))
    training = {"checkpoint": str(args.checkpoint)} | ({"note": args.note} if args.note else {})
    manifest = export_checkpoint(
        args.checkpoint,
        args.out,
        variants=variants,
        force=args.force,
        seed=args.seed,
        training=training,
        action_selection="sample" if args.sample else "greedy",
        sign_key=_key(args.sign_key),
    )
    print(f"wrote {args.out}" + (" (signed)" if args.sign_key else ""))
    print(_variants_line(manifest))
    return 0


def _key(path: Path | None) -> bytes | None:
    from policy_export.bundle import read_key

    return None if path is None else read_key(path)


def _signature_state(manifest: dict[str, Any], key: bytes | None) -> str:
    if key is not None:
        return "signature verified"
    return "signed (not checked: no --key)" if "signature" in manifest else "unsigned"


def _verify(args: argparse.Namespace) -> int:
    from policy_export.bundle import VARIANTS, verify_bundle

    key = _key(args.key)
    manifest = verify_bundle(args.dir, key)
    kept = sorted({v for a in manifest["agents"] for v in a["models"]}, key=VARIANTS.index)
    print(
        f"OK {args.dir}: format {manifest['format_version']}, {len(manifest['agents'])} agents, "
        f"variants {', '.join(kept)}, opset {manifest['opset']}, layout {manifest['layout']['hash'][:12]}, "
        f"manifest {manifest['manifest_sha256'][:12]}, {_signature_state(manifest, key)}, "
        f"{len(manifest['files'])} files verified"
    )
    return 0


def _rehash(args: argparse.Namespace) -> int:
    from policy_export.bundle import rehash_bundle

    manifest = rehash_bundle(args.dir, _key(args.key))
    print(
        f"rehashed {args.dir}: manifest {manifest['manifest_sha256'][:12]}"
        + (", signed" if args.key else ", unsigned")
    )
    return 0


def _variants_line(manifest: dict[str, Any]) -> str:
    parts = []
    for variant, s in manifest["variants"].items():
        state = "kept" if s["kept"] else "dropped"
        parts.append(
            f"{variant} {state} (greedy {100 * s['min_greedy_agreement']:.2f}%, "
            f"max |Δlogit| {s['max_abs_logit_diff']:.2g})"
        )
    return "variants    " + "; ".join(parts)


def _action_name(action: dict[str, Any]) -> str:
    """``1 +x forward``: the index, the sign and axis of its ENU direction (as the docs name
    moves), and the layout's word for it."""
    axes = [f"{'+' if d > 0 else '−'}{axis}" for axis, d in zip("xyz", action["direction_enu"]) if d]
    return " ".join([str(action["index"]), *axes, action["name"]])


def _info(args: argparse.Namespace) -> int:
    from policy_export.bundle import BundleError, read_manifest

    status, code, failure = "verified", 0, None
    try:
        m = read_manifest(args.dir)
    except BundleError as exc:
        failure = exc
        try:
            m = json.loads((args.dir / "manifest.json").read_text())
        except (OSError, ValueError):
            raise exc from None  # nothing to show: the one-line error
        status, code = f"VERIFICATION FAILED: {exc}", 2
    if args.json:
        print(json.dumps(m, indent=2))
        return code
    try:
        print(_info_text(args.dir, m, status))
    except (KeyError, TypeError, AttributeError, ValueError):
        if failure is None:
            raise
        raise failure from None  # too broken to describe: the one-line error
    return code


def _info_text(path: Path, m: dict[str, Any], status: str) -> str:
    """The manifest ``m`` of the bundle at ``path``, human-readable."""
    w, layout = m["world"], m["layout"]
    shown = ("algo", "seed", "steps", "code_revision", "world", "run_config")
    training = {k: v for k, v in m.get("training", {}).items() if k not in shown}
    run_config = m.get("training", {}).get("run_config") or {}
    for section in ("train", "algo"):  # the world is printed below
        if isinstance(run_config.get(section), dict):
            training[section] = " ".join(f"{k}={v}" for k, v in run_config[section].items())
    lines = [
        f"bundle      {path} (format {m['format_version']}, {status})",
        f"manifest    sha256 {m.get('manifest_sha256')}, {_signature_state(m, None)}",
        f"policy      {m['algorithm']}, seed {m['seed']}, {m['training_steps']} training steps, "
        f"code {m['code_revision']}",
        *(f"  {k:<14}{v}" for k, v in training.items()),
        f"exported    {m.get('created_utc')} by code {m.get('export_code_revision')}, opset {m['opset']}, "
        + ", ".join(f"{k} {v}" for k, v in m.get("exporter", {}).items()),
        f"layout      {layout['size']} floats for {layout['n_agents']} UAVs, hash {layout['hash']}",
        *(f"  {f['name']:<10}{f['start']}:{f['start'] + f['size']}" for f in layout["fields"]),
        "actions     " + ", ".join(_action_name(a) for a in layout["actions"]),
        f"world       {w['map_size']}x{w['map_size']} cells, {w['n_buildings']} buildings, "
        f"{w['max_small']} small + {w['max_big']} big boxes, dt {w['dt_s']} s, "
        f"speed {w['speed_u_per_s']} u/s, unit_m {m['unit_m']} m/u",
        "io          "
        + ", ".join(f"{i['name']} {i['dtype']} {tuple(i['shape'])}" for i in m["io"]["inputs"])
        + " -> "
        + ", ".join(f"{o['name']} {o['dtype']} {tuple(o['shape'])}" for o in m["io"]["outputs"]),
        _variants_line(m),
        f"parity      {m['parity']['n_observations']} observations "
        f"({', '.join(f'{k} {v}' for k, v in m['parity']['sources'].items())}), fp32 logits within "
        f"{m['parity']['logit_atol']} + {m['parity']['logit_rtol']}·|logit|",
        "files",
        *(
            f"  {name:<20}{f['variant']:<6}{f['bytes'] / 1e3:8.1f} kB  sha256 {f['sha256'][:16]}…"
            for name, f in m["files"].items()
        ),
    ]
    return "\n".join(lines)


def _torch_model(manifest: dict[str, Any], checkpoint: Path | None) -> tuple[Any, str]:
    """Agent 0's torch actor for the comparison, and what it is.

    ``--checkpoint``, else the checkpoint the bundle was exported from if it is still there,
    else an untrained checkpoint of the bundle's algorithm and world (same architecture).
    """
    import tempfile

    from uavlds.config import config_from_dict
    from uavlds.learn.checkpoint import load_actor, write_untrained_checkpoint

    if checkpoint is not None and not checkpoint.exists():
        raise UserError(f"{checkpoint}: no such checkpoint")
    source = checkpoint or Path(manifest.get("training", {}).get("checkpoint", "-"))
    if source.exists():
        return load_actor(source)[0].agent(0), str(source)
    with tempfile.TemporaryDirectory() as tmp:
        world = config_from_dict(manifest["world"])
        path = write_untrained_checkpoint(Path(tmp) / "untrained", manifest["algorithm"], world)
        return load_actor(path)[0].agent(0), f"untrained {manifest['algorithm']} actor (same architecture)"


def _bench(args: argparse.Namespace) -> int:
    from policy_export.bundle import read_manifest

    manifest = read_manifest(args.bundle)  # a clear error before starting a subprocess
    if args.iters < 100:
        raise UserError(f"--iters: at least 100, got {args.iters}")
    # ONNX Runtime first, in a fresh process that never imports torch (like flightlink).
    proc = subprocess.run(
        [sys.executable, "-m", "policy_export.bench", str(args.bundle), str(args.iters), args.variant],
        capture_output=True,
        text=True,
        check=False,
    )
    if proc.returncode != 0:
        raise UserError(f"ONNX Runtime benchmark failed: {proc.stderr.strip().splitlines()[-1]}")
    result = json.loads(proc.stdout.strip().splitlines()[-1])

    from policy_export.bench import bench_torch

    module, torch_model = _torch_model(manifest, args.checkpoint)
    n, d = manifest["layout"]["n_agents"], manifest["layout"]["size"]
    result |= bench_torch(module, d, args.iters)
    result["torch_model"] = torch_model

    lat = result["latency_us"]
    rows = [
        ("", "onnxruntime", "torch"),
        ("1 obs, median µs", f"{lat['median']:.1f}", f"{result['torch_latency_us']:.1f}"),
        ("1 obs, p99 µs", f"{lat['p99']:.1f}", f"{result['torch_p99_us']:.1f}"),
        ("5 obs one call, median µs", f"{result['batch5_latency_us']:.1f}", ""),
        (f"fleet act ({n} models), µs", f"{result['fleet_act_us']:.1f}", ""),
        ("batch 1024, obs/s", f"{result['batch1024_per_s']:,.0f}", f"{result['torch_batch1024_per_s']:,.0f}"),
    ]
    print(f"policy inference, one thread: {args.bundle} ({args.variant}); torch: {torch_model}")
    print(f"torch in sys.modules during the ONNX Runtime run: {result['torch_loaded']}")
    for r in rows:
        print(f"  {r[0]:<28}{r[1]:>12}{r[2]:>12}")
    if args.json:
        print(json.dumps(result))
    return 0
