"""The onboard policy: this vehicle's ONNX actor from a verified bundle, and the move it picks.

The bundle loader (``policy_export.bundle``, torch-free) verifies the manifest's and every
file's hash, the signature when a bundle key is given, format, opset, that the manifest's
entries agree with each other and that its observation layout is the one ``uavlds`` builds
here; then every agent's model (not only this vehicle's) is loaded and run once, so a bundle
that ``uavlds bundle verify`` refuses never flies. flightlink refuses to start on any
mismatch. On top, this module checks that the bundle has an actor for this vehicle and reads
the world the policy was trained in (decision period, speed, ``unit_m``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flightlink.errors import BundleRefused
from uavlds.config import WorldConfig, config_from_dict
from uavlds.layout import ACTION_DIRECTIONS, N_ACTIONS, sample_moves

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Decision:
    """The policy's output for one observation."""

    logits: np.ndarray
    """(7,) float32."""
    action: int
    """Action index (``uavlds.layout.ACTIONS``): the greedy one, or the draw of a sampling bundle."""
    u: float | None = None
    """The uniform draw behind a sampled action (logged, so replay reproduces it); None if greedy."""


class Policy:
    """Agent ``vehicle_id``'s actor of the bundle at ``path``.

    A bundle exported with ``--sample`` (manifest ``action_selection: sample``) draws each move
    from the policy's distribution, from a generator seeded with ``[0, vehicle_id]``.
    """

    def __init__(
        self, path: str | Path, vehicle_id: int, threads: int = 1, key_file: str | Path | None = None
    ) -> None:
        # onnxruntime: imported when a policy is needed
        from policy_export.bundle import check_models, load_bundle, read_key

        key = None if key_file is None else read_key(key_file)
        self.bundle = load_bundle(path, threads=threads, key=key)
        manifest = self.bundle.manifest
        if not 0 <= vehicle_id < self.bundle.n_agents:
            raise BundleRefused(
                f"{path}: vehicle {vehicle_id} has no actor in this bundle (agents 0..{self.bundle.n_agents - 1})"
            )
        check_models(path, manifest)
        self.world: WorldConfig = config_from_dict(manifest["world"])  # checked by the loader
        self.path, self.vehicle_id = Path(path), vehicle_id
        self.layout_hash: str = manifest["layout"]["hash"]
        self._agent = self.bundle.agent(vehicle_id)
        self.sampled = self.bundle.action_selection == "sample"
        self._rng = np.random.default_rng([0, vehicle_id])
        log.info(
            "policy: %s agent %d (%s), manifest %s, %s",
            path,
            vehicle_id,
            manifest.get("algorithm", manifest.get("algo", "?")),
            manifest["manifest_sha256"][:12],
            "signature verified" if key is not None else "signature not checked (no bundle key)",
        )

    @property
    def n_agents(self) -> int:
        return self.bundle.n_agents

    def decide(self, obs: np.ndarray, u: float | None = None) -> Decision:
        """obs (D,) float32 -> logits and the action: greedy (argmax, first on ties, as the
        model's own), or for a sampling bundle a draw with the uniform ``u`` (default: the next
        of this vehicle's generator)."""
        logits = self._agent.logits(obs[None, :])[0]
        if not self.sampled:
            return Decision(logits, int(np.argmax(logits)))
        u = float(self._rng.random()) if u is None else float(u)
        return Decision(logits, int(sample_moves(logits[None], np.array([u]))[0]), u)

    def velocity(self, action: int) -> np.ndarray:
        """The move's commanded velocity (3,) ENU u/s: ``speed * direction``, as in training."""
        if not 0 <= action < N_ACTIONS:
            raise ValueError(f"action {action} outside 0..{N_ACTIONS - 1}")
        return ACTION_DIRECTIONS[action] * np.float32(self.world.speed_u_per_s)
