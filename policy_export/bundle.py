"""Load and verify a policy bundle, with ONNX Runtime only (no torch, no ``onnx`` package).

A bundle is a directory with one ONNX actor per agent and a ``manifest.json`` that describes
them (the format is in ``docs/export.md``). Onboard processes import this module, so it must
stay light: numpy, onnxruntime and the numpy-only parts of ``uavlds``.

Usage::

    bundle = load_bundle("bundles/default")      # verifies hashes, format, layout, opset
    policy = bundle.agent(2)                     # UAV 2's own actor (ONNX session made here)
    actions = policy.act(obs)                    # obs (n, D) float32 -> (n,) int64
    fleet_actions = bundle.act(fleet_obs)        # (E, N, D) -> (E, N): agent i's model on column i

Every problem with a bundle raises :class:`BundleError`, whose message names the problem.

The manifest is covered by its own hash (``manifest_sha256``: sha256 of its canonical JSON
without the hash and the signature), so an edit after export is refused like a changed model
file. That protects against accidents (a hand edit, a bad copy, a merge), not against someone
with write access, who can re-hash; an optional ``signature`` (HMAC-SHA256 of the manifest
hash with a key the exporter and the vehicles share) does: without the key nobody can make a
bundle that a loader given the key accepts.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
import os
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort

from uavlds.config import ConfigError, config_from_dict
from uavlds.keyfile import KeyFileError, read_key_file
from uavlds.layout import N_ACTIONS, ObservationLayout, sample_fleet_moves

log = logging.getLogger(__name__)

FORMAT_VERSION = 1
"""Version of the bundle format this loader reads; bumped when the manifest's meaning changes."""
MANIFEST = "manifest.json"
VARIANTS = ("fp32", "fp16", "int8")
"""Model variants: exact float32; float16 weights and arithmetic; int8 dynamic quantisation."""
MIN_OPSET, MAX_OPSET = 17, 23
"""ONNX (default domain) opsets the loader accepts: those tested with the pinned onnxruntime."""
INPUT_NAME = "obs"
OUTPUT_NAMES = ("logits", "action")
"""Every model maps ``obs (batch, D) float32`` to ``logits (batch, 7) float32, action (batch,) int64``."""
ACTION_SELECTIONS = ("greedy", "sample")
"""How a bundle's moves are picked from its logits (manifest ``action_selection``, default
greedy): the most likely move, or a draw from the policy's distribution (the stochastic policy
the SAC-family learners optimise and the paper's curves report)."""
MANIFEST_HASH = "manifest_sha256"
SIGNATURE = "signature"
SIGNATURE_ALGORITHM = "hmac-sha256"
"""The manifest's integrity entries: its own hash and the optional signature (neither is hashed)."""


class BundleError(Exception):
    """A policy bundle is missing, malformed, tampered with or incompatible; the message says which."""

    user_error = True


def sha256_file(path: Path) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def manifest_digest(manifest: dict[str, Any]) -> str:
    """sha256 (hex) of the manifest's canonical JSON, leaving out its hash and its signature.

    Canonical: Python's ``json.dumps`` with sorted keys, no whitespace, UTF-8 (``ensure_ascii
    =False``), so key order, indentation and line endings of the file do not matter, and every
    value (a number, a world field, a note) does.
    """
    body = {k: v for k, v in manifest.items() if k not in (MANIFEST_HASH, SIGNATURE)}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    blob = text.encode("utf-8", "surrogatepass")  # JSON may spell a lone surrogate ("\\ud800")
    return hashlib.sha256(blob).hexdigest()


def read_key(path: str | Path) -> bytes:
    """A bundle signing key from its file (:mod:`uavlds.keyfile`: 64 hex digits or a passphrase)."""
    try:
        return read_key_file(path, "bundle key")
    except KeyFileError as exc:
        raise BundleError(str(exc)) from None


def sign_digest(digest: str, key: bytes) -> str:
    """HMAC-SHA256 (hex) of the manifest hash's 64 hex characters with ``key``."""
    return hmac.new(key, digest.encode("ascii"), hashlib.sha256).hexdigest()


def io_spec(obs_size: int) -> dict[str, Any]:
    """The manifest's ``io`` entry: the one input and two outputs every model has."""
    return {
        "inputs": [{"name": INPUT_NAME, "dtype": "float32", "shape": ["batch", obs_size]}],
        "outputs": [
            {"name": "logits", "dtype": "float32", "shape": ["batch", N_ACTIONS]},
            {
                "name": "action",
                "dtype": "int64",
                "shape": ["batch"],
                "meaning": "argmax of logits (first on ties): index into layout.actions",
            },
        ],
    }


def _varint(blob: bytes, pos: int) -> tuple[int, int]:
    """Decode a protobuf varint at ``pos``; returns (value, next position)."""
    value = shift = 0
    while True:
        if pos >= len(blob):
            raise ValueError("truncated varint")
        byte = blob[pos]
        value |= (byte & 0x7F) << shift
        pos += 1
        if byte < 0x80:
            return value, pos
        shift += 7


def _fields(blob: bytes) -> list[tuple[int, int, Any]]:
    """Top-level protobuf fields of ``blob``: (number, wire type, int or bytes)."""
    out, pos = [], 0
    while pos < len(blob):
        key, pos = _varint(blob, pos)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, pos = _varint(blob, pos)
        elif wire == 2:
            size, pos = _varint(blob, pos)
            value, pos = blob[pos : pos + size], pos + size
            if pos > len(blob):
                raise ValueError("truncated field")
        elif wire in (1, 5):
            size = 8 if wire == 1 else 4
            value, pos = blob[pos : pos + size], pos + size
        else:
            raise ValueError(f"unsupported wire type {wire}")
        out.append((number, wire, value))
    return out


def model_opsets(path: Path) -> dict[str, int]:
    """Opset of each operator domain an ONNX file imports (``""`` is the default domain).

    Reads ``ModelProto.opset_import`` (field 8: ``domain`` = 1, ``version`` = 2) straight from
    the protobuf wire format, so that checking a bundle needs neither ``onnx`` nor torch.
    """
    try:
        opsets = {}
        for number, wire, value in _fields(path.read_bytes()):
            if number == 8 and wire == 2:
                entry = {n: v for n, _, v in _fields(value)}
                opsets[bytes(entry.get(1, b"")).decode()] = int(entry.get(2, 0))
    except (ValueError, UnicodeDecodeError) as exc:
        raise BundleError(f"{path}: not a valid ONNX file ({exc})") from None
    if "" not in opsets and "ai.onnx" not in opsets:
        raise BundleError(f"{path}: not a valid ONNX file (it imports no ONNX opset)")
    return opsets


def _get(manifest: dict, key: str, kind: type | tuple[type, ...], where: str = "") -> Any:
    """``manifest[key]`` checked for type; a missing or mistyped entry raises BundleError."""
    if key not in manifest:
        raise BundleError(f"malformed manifest: missing {where}{key!r}")
    value = manifest[key]
    if not isinstance(value, kind) or (isinstance(value, bool) and kind is int):
        raise BundleError(f"malformed manifest: {where}{key!r} has the wrong type ({type(value).__name__})")
    return value


def read_manifest(path: str | Path, key: bytes | None = None) -> dict[str, Any]:
    """Parse and check the manifest of the bundle at ``path`` (a directory) without opening models.

    Checks the format version, the manifest's own hash (and with ``key`` its signature, which
    must then be present), that its entries agree with each other and with this ``uavlds``
    (layout, io, world, the training record), every file's sha256, and each model's opset
    against the manifest and the supported range.
    """
    root = Path(path)
    manifest = _parse(root)
    _check_integrity(root, manifest, key)
    _check_content(root, manifest)
    return manifest


def _parse(root: Path) -> dict[str, Any]:
    """The manifest JSON of the bundle at ``root``, of a format this loader reads."""
    if not root.is_dir():
        raise BundleError(f"{root}: no such bundle directory")
    manifest_path = root / MANIFEST
    if not manifest_path.is_file():
        raise BundleError(f"{root}: not a bundle (no {MANIFEST}); export one with `uavlds export`")
    try:
        manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as exc:
        raise BundleError(f"{manifest_path}: malformed manifest JSON ({exc})") from None
    if not isinstance(manifest, dict):
        raise BundleError(f"{manifest_path}: malformed manifest (expected a JSON object)")
    version = _get(manifest, "format_version", int)
    if version > FORMAT_VERSION:
        raise BundleError(
            f"{root}: bundle format {version} is newer than this loader reads ({FORMAT_VERSION}); "
            "upgrade uavlds or re-export the bundle with this version"
        )
    if version < 1:
        raise BundleError(f"{root}: malformed manifest: format_version {version}")
    return manifest


def _check_integrity(root: Path, manifest: dict[str, Any], key: bytes | None) -> None:
    """The manifest hash matches its content; with ``key``, the signature matches the hash."""
    recorded = manifest.get(MANIFEST_HASH)
    if recorded is None:
        raise BundleError(
            f"{root / MANIFEST}: the manifest has no {MANIFEST_HASH} (it predates hashed manifests); "
            f"check it and run `uavlds bundle rehash {root}`, or re-export the bundle"
        )
    digest = manifest_digest(manifest)
    if not isinstance(recorded, str) or not hmac.compare_digest(recorded, digest):
        raise BundleError(
            f"{root / MANIFEST}: {MANIFEST_HASH} mismatch (the manifest changed after export: "
            f"{digest[:12]}… vs {str(recorded)[:12]}… recorded); restore or re-export it "
            f"(after an edit you mean, `uavlds bundle rehash {root}`)"
        )
    signature = manifest.get(SIGNATURE)
    if signature is not None and (
        not isinstance(signature, dict)
        or signature.get("algorithm") != SIGNATURE_ALGORITHM
        or not isinstance(signature.get("value"), str)
    ):
        raise BundleError(
            f"{root}: malformed manifest: {SIGNATURE} must be "
            f'{{"algorithm": "{SIGNATURE_ALGORITHM}", "value": HEX}}'
        )
    if key is None:
        return
    if signature is None:
        raise BundleError(
            f"{root}: the bundle is not signed and a bundle key was given; sign it with "
            f"`uavlds bundle rehash {root} --key FILE` (or `uavlds export --sign-key FILE`)"
        )
    if not hmac.compare_digest(signature["value"], sign_digest(digest, key)):
        raise BundleError(
            f"{root}: the manifest's signature does not match the bundle key (signed with another "
            "key, or the bundle was changed and re-hashed by someone without the key)"
        )


def _check_content(root: Path, manifest: dict[str, Any]) -> None:
    """The entries agree with each other, with this ``uavlds`` and with the files on disk."""
    layout = _get(manifest, "layout", dict)
    ours = _check_layout(root, layout)
    _check_records(root, manifest, ours)
    _check_files(root, _get(manifest, "files", dict))
    opset = _get(manifest, "opset", int)
    if not MIN_OPSET <= opset <= MAX_OPSET:
        raise BundleError(
            f"{root}: opset {opset} is outside the range this loader supports ({MIN_OPSET}..{MAX_OPSET}); "
            "re-export with `uavlds export`"
        )
    if manifest.get("action_selection", "greedy") not in ACTION_SELECTIONS:
        raise BundleError(
            f"{root}: malformed manifest: action_selection {manifest['action_selection']!r} "
            f"(known: {', '.join(ACTION_SELECTIONS)})"
        )
    agents = _get(manifest, "agents", list)
    if len(agents) != ours.n_agents:
        raise BundleError(
            f"{root}: malformed manifest: {len(agents)} agents listed, layout has {ours.n_agents}"
        )
    for i, entry in enumerate(agents):
        models = _get(entry, "models", dict, f"agents[{i}].") if isinstance(entry, dict) else None
        if not models or "fp32" not in models or entry.get("index") != i:
            raise BundleError(f"{root}: malformed manifest: agents[{i}] has no fp32 model or another index")
        for variant, name in models.items():
            record = manifest["files"].get(name) if isinstance(name, str) else None
            if variant not in VARIANTS or record is None:
                raise BundleError(f"{root}: malformed manifest: agents[{i}].models.{variant} = {name!r}")
            if record.get("agent") != i or record.get("variant") != variant:
                raise BundleError(
                    f"{root}: malformed manifest: files[{name!r}] says agent {record.get('agent')!r} "
                    f"variant {record.get('variant')!r}, agents[{i}].models says agent {i} variant {variant}"
                )
            opsets = model_opsets(root / name)
            file_opset = opsets.get("", opsets.get("ai.onnx"))
            if file_opset != opset:
                raise BundleError(f"{root / name}: opset {file_opset} in the file, the manifest says {opset}")


def _check_files(root: Path, files: dict) -> None:
    """Every listed file exists with the recorded sha256 (the manifest has its own hash)."""
    for name, entry in files.items():
        if not isinstance(entry, dict) or not isinstance(entry.get("sha256"), str):
            raise BundleError(f"{root}: malformed manifest: files[{name!r}] has no sha256")
        path = root / name
        if Path(name).name != name or name in (".", "..", MANIFEST):
            raise BundleError(f"{root}: malformed manifest: file name {name!r} is not a plain name")
        if not path.is_file():
            raise BundleError(f"{path}: missing file listed in the manifest")
        digest = sha256_file(path)
        if digest != entry["sha256"]:
            raise BundleError(
                f"{path}: sha256 mismatch (the file changed after export: "
                f"{digest[:12]}… vs {entry['sha256'][:12]}… in the manifest); restore or re-export it"
            )


def _check_layout(root: Path, layout: dict) -> ObservationLayout:
    """The bundle's observation layout is the one this ``uavlds`` builds: same hash, and every
    entry the same as that layout's (size, slices, sensors, action table, rays)."""
    n_agents = _get(layout, "n_agents", int, "layout.")
    recorded = _get(layout, "hash", str, "layout.")
    if not 2 <= n_agents <= 1024:
        raise BundleError(f"{root}: malformed manifest: layout.n_agents = {n_agents}")
    ours = ObservationLayout(n_agents)
    if recorded != ours.hash:
        raise BundleError(
            f"{root}: observation layout mismatch: the bundle was built for layout {recorded[:12]}…, "
            f"this uavlds builds {ours.hash[:12]}… for {n_agents} UAVs; re-export it from a checkpoint "
            "trained with this code"
        )
    for name, value in ours.to_dict().items():
        if layout.get(name) != value:
            raise BundleError(
                f"{root}: malformed manifest: layout.{name} = {_short(layout.get(name))}, but layout "
                f"{recorded[:12]}… has {_short(value)}"
            )
    return ours


def _check_records(root: Path, manifest: dict[str, Any], layout: ObservationLayout) -> None:
    """io, world and the training record agree with the layout and with each other."""
    if manifest.get("io") != io_spec(layout.size):
        raise BundleError(
            f"{root}: malformed manifest: io = {_short(manifest.get('io'))}, expected obs (batch, "
            f"{layout.size}) float32 -> logits (batch, {N_ACTIONS}) float32, action (batch,) int64"
        )
    try:
        world = config_from_dict(_get(manifest, "world", dict))
    except ConfigError as exc:
        raise BundleError(f"{root}: malformed manifest: {exc}") from None
    training = manifest.get("training", {})
    if not isinstance(training, dict):
        raise BundleError(f"{root}: malformed manifest: 'training' has the wrong type")
    run_world = (
        training.get("run_config", {}).get("world") if isinstance(training.get("run_config"), dict) else None
    )
    expected = {  # manifest entry -> (its value, what it must equal); training entries where present
        "world.n_uavs": (world.n_uavs, layout.n_agents),
        "unit_m": (manifest.get("unit_m"), world.unit_m),
        "training.layout_hash": (training.get("layout_hash", layout.hash), layout.hash),
        "training.obs_dim": (training.get("obs_dim", layout.size), layout.size),
        "training.n_agents": (training.get("n_agents", layout.n_agents), layout.n_agents),
        "training.n_actions": (training.get("n_actions", N_ACTIONS), N_ACTIONS),
        "training.algo": (training.get("algo", manifest.get("algorithm")), manifest.get("algorithm")),
        "training.seed": (training.get("seed", manifest.get("seed")), manifest.get("seed")),
        "training.steps": (
            training.get("steps", manifest.get("training_steps")),
            manifest.get("training_steps"),
        ),
        "training.run_config.world": (run_world or manifest["world"], manifest["world"]),
    }
    for name, (value, want) in expected.items():
        if value != want:
            raise BundleError(
                f"{root}: malformed manifest: {name} = {_short(value)} disagrees with {_short(want)} "
                "(layout, world and training record must describe the same policy)"
            )


def _short(value: Any, limit: int = 60) -> str:
    """``value`` as JSON, cut to ``limit`` characters (for one-line messages)."""
    text = json.dumps(value, sort_keys=True)
    return text if len(text) <= limit else text[: limit - 1] + "…"


class AgentPolicy:
    """One agent's ONNX actor: greedy actions (or logits) for a batch of its observations.

    Not thread-safe: the single-observation fast path reuses preallocated buffers; use one
    object per thread.
    """

    def __init__(self, path: Path, obs_size: int, threads: int = 1) -> None:
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        opts.log_severity_level = 3  # errors only: ORT's warnings would flood an onboard log
        try:
            self.session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own (unexported) exception types
            raise BundleError(f"{path}: onnxruntime cannot load the model ({exc})") from None
        inputs, outputs = self.session.get_inputs(), self.session.get_outputs()
        if [(i.name, i.type, len(i.shape), i.shape[1:]) for i in inputs] != [
            (INPUT_NAME, "tensor(float)", 2, [obs_size])
        ]:
            raise BundleError(
                f"{path}: expected one float32 input {INPUT_NAME!r} of shape (batch, {obs_size})"
            )
        if [(o.name, o.type, len(o.shape), o.shape[1:]) for o in outputs] != [
            ("logits", "tensor(float)", 2, [N_ACTIONS]),
            ("action", "tensor(int64)", 1, []),
        ]:
            raise BundleError(
                f"{path}: expected outputs logits (batch, {N_ACTIONS}) float32 and action (batch,) int64, "
                f"got {[(o.name, o.shape, o.type) for o in outputs]}"
            )
        self.path, self.obs_size = path, obs_size
        # One observation (the onboard case): buffers bound once, so a call copies D floats in,
        # runs, and copies the results out (faster than session.run with a fresh feed dict).
        self._obs1 = np.zeros((1, obs_size), np.float32)
        self._logits1 = np.zeros((1, N_ACTIONS), np.float32)
        self._act1 = np.zeros((1,), np.int64)
        self._obs1_ort = ort.OrtValue.ortvalue_from_numpy(self._obs1)  # shares _obs1's memory
        self._binding = self.session.io_binding()
        self._binding.bind_ortvalue_input(INPUT_NAME, self._obs1_ort)
        for name, buf in (("logits", self._logits1), ("action", self._act1)):
            self._binding.bind_output(name, "cpu", 0, buf.dtype, list(buf.shape), buf.ctypes.data)

    def _run_one(self, obs: np.ndarray) -> None:
        self._obs1[...] = obs
        self.session.run_with_iobinding(self._binding)

    def _check(self, obs: np.ndarray) -> np.ndarray:
        if obs.ndim != 2 or obs.shape[1] != self.obs_size:
            raise ValueError(f"obs: expected shape (n, {self.obs_size}), got {obs.shape}")
        return np.ascontiguousarray(obs, dtype=np.float32)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Greedy actions: obs (n, D) float32 -> (n,) int64 action indices (uavlds.layout.ACTIONS)."""
        if obs.shape == self._obs1.shape:
            self._run_one(obs)
            return self._act1.copy()
        return self.session.run(["action"], {INPUT_NAME: self._check(obs)})[0]

    def logits(self, obs: np.ndarray) -> np.ndarray:
        """Action logits: obs (n, D) float32 -> (n, 7) float32."""
        return self.infer(obs)[0]

    def infer(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Both outputs of one run: obs (n, D) -> logits (n, 7) float32, greedy actions (n,) int64."""
        if obs.shape == self._obs1.shape:
            self._run_one(obs)
            return self._logits1.copy(), self._act1.copy()
        logits, actions = self.session.run(list(OUTPUT_NAMES), {INPUT_NAME: self._check(obs)})
        return logits, actions


class Bundle:
    """A verified bundle: its manifest and, on demand, each agent's :class:`AgentPolicy`.

    :meth:`act` picks moves as the manifest's ``action_selection`` says; sampled bundles draw
    from a generator seeded with ``sample_seed``.
    """

    def __init__(
        self, path: Path, manifest: dict[str, Any], variant: str, threads: int, sample_seed: int = 0
    ) -> None:
        self.path, self.manifest, self.variant, self.threads = path, manifest, variant, threads
        self.layout = ObservationLayout(manifest["layout"]["n_agents"])
        self.action_selection: str = manifest.get("action_selection", "greedy")
        self.rng = np.random.default_rng(sample_seed)
        self._agents: dict[int, AgentPolicy] = {}

    @property
    def n_agents(self) -> int:
        return self.layout.n_agents

    @cached_property
    def model_files(self) -> list[Path]:
        """Path of each agent's model of this bundle's variant, in agent order."""
        return [self.path / entry["models"][self.variant] for entry in self.manifest["agents"]]

    def agent(self, index: int) -> AgentPolicy:
        """Agent ``index``'s actor; its ONNX Runtime session is created on first use and kept."""
        if not 0 <= index < self.n_agents:
            raise BundleError(f"{self.path}: no agent {index} (the bundle has agents 0..{self.n_agents - 1})")
        if index not in self._agents:
            self._agents[index] = AgentPolicy(self.model_files[index], self.layout.size, self.threads)
        return self._agents[index]

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Fleet actions: obs (E, N, D) float32 -> (E, N) int64, agent i's model on ``obs[:, i]``."""
        if obs.ndim != 3 or obs.shape[1:] != (self.n_agents, self.layout.size):
            raise ValueError(f"obs: expected shape (E, {self.n_agents}, {self.layout.size}), got {obs.shape}")
        if self.action_selection == "sample":
            logits = np.stack([self.agent(i).logits(obs[:, i]) for i in range(self.n_agents)], axis=1)
            return sample_fleet_moves(logits, self.rng)
        return np.stack([self.agent(i).act(obs[:, i]) for i in range(self.n_agents)], axis=1).astype(np.int64)


def load_bundle(
    path: str | Path, threads: int = 1, variant: str = "fp32", sample_seed: int = 0, key: bytes | None = None
) -> Bundle:
    """Verify the bundle at ``path`` (see :func:`read_manifest`) and return it.

    Args:
        path: the bundle directory.
        threads: ONNX Runtime intra-op threads per session (1 suits one observation per call).
        variant: which model files to run: "fp32", or "fp16"/"int8" where the bundle kept them.
        sample_seed: seed of :meth:`Bundle.act`'s draws when the bundle samples its moves.
        key: the bundle key (:func:`read_key`): the manifest must then carry its signature.
    """
    if not isinstance(threads, int) or threads < 1:
        raise BundleError(f"threads: must be a positive integer, got {threads!r}")
    manifest = read_manifest(path, key)
    missing = [i for i, a in enumerate(manifest["agents"]) if variant not in a["models"]]
    if missing:
        kept = sorted(set.intersection(*(set(a["models"]) for a in manifest["agents"])))
        raise BundleError(f"{path}: no {variant!r} variant in this bundle (it has {', '.join(kept)})")
    log.info(
        "loaded bundle %s (%s, %d agents, layout %s)",
        path,
        variant,
        len(manifest["agents"]),
        manifest["layout"]["hash"][:12],
    )
    return Bundle(Path(path), manifest, variant, threads, sample_seed)


PROBE_ROWS = 64
"""Observations every model runs on in :func:`check_models` (seeded, so every check is the same)."""


def check_models(path: str | Path, manifest: dict[str, Any]) -> None:
    """Load and run every model the manifest lists (every agent, every variant) in ONNX Runtime.

    Each must load with the expected inputs and outputs and, on zeros and :data:`PROBE_ROWS`
    seeded observations, give finite logits of shape (n, 7) whose argmax (first on ties) is its
    ``action`` output. What ``uavlds bundle verify`` and flightlink check before flying one
    agent of it: a bundle with one broken actor is refused by every vehicle, not only by its own.
    """
    root = Path(path)
    size = manifest["layout"]["size"]
    probe = np.random.default_rng(0).uniform(-4, 4, (PROBE_ROWS, size)).astype(np.float32)
    probe[0] = 0.0
    for entry in manifest["agents"]:
        for name in entry["models"].values():
            session = AgentPolicy(root / name, size).session
            try:
                logits, actions = session.run(list(OUTPUT_NAMES), {INPUT_NAME: probe})
            except Exception as exc:  # onnxruntime's own exception types
                raise BundleError(f"{root / name}: the model fails to run ({exc})") from None
            if logits.shape != (PROBE_ROWS, N_ACTIONS) or actions.shape != (PROBE_ROWS,):
                raise BundleError(
                    f"{root / name}: outputs of shape {logits.shape}, {actions.shape} on {PROBE_ROWS} rows"
                )
            if not np.isfinite(logits).all() or not np.array_equal(actions, logits.argmax(axis=1)):
                raise BundleError(f"{root / name}: its action output is not the argmax of its finite logits")


def verify_bundle(path: str | Path, key: bytes | None = None) -> dict[str, Any]:
    """Everything a bundle must pass to fly: :func:`read_manifest` and :func:`check_models`."""
    manifest = read_manifest(path, key)
    check_models(path, manifest)
    return manifest


def rehash_bundle(path: str | Path, key: bytes | None = None) -> dict[str, Any]:
    """Record the manifest's hash (and with ``key`` its signature) after every other check.

    For a bundle exported before manifests were hashed, or a manifest edited on purpose: the
    files' sha256, the consistency checks and :func:`check_models` must pass; only the
    manifest's own hash is not checked (it is what this writes). The file is replaced
    atomically. Returns the new manifest.
    """
    root = Path(path)
    manifest = _parse(root)
    _check_content(root, manifest)
    check_models(root, manifest)
    manifest = {k: v for k, v in manifest.items() if k not in (MANIFEST_HASH, SIGNATURE)}
    write_manifest(root, manifest, key)
    return manifest


def write_manifest(root: Path, manifest: dict[str, Any], key: bytes | None = None) -> None:
    """Add ``manifest_sha256`` (and with ``key`` the signature) to ``manifest`` and write it to
    ``root/manifest.json`` atomically (a temporary file moved into place)."""
    digest = manifest_digest(manifest)
    manifest[MANIFEST_HASH] = digest
    if key is not None:
        manifest[SIGNATURE] = {"algorithm": SIGNATURE_ALGORITHM, "value": sign_digest(digest, key)}
    tmp = root / f".{MANIFEST}.tmp"
    tmp.write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, root / MANIFEST)
