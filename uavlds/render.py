"""Pictures of an episode: a top view (x-y) and a side view (x-z) of one world.

Buildings (grey, labelled with their height), the big hub (B) and small hub (S), every box's
pad (square: big, circle: small; filled once delivered), waiting boxes above their hubs,
each UAV's track and position (a ring when it holds a small box, a diamond for a big one),
and the tether of every lifted big box (a line between its pair with the box at the midpoint).
Matplotlib with the Agg backend; GIFs through Pillow.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uavlds.config import WorldConfig
from uavlds.env.vector import VectorEnv
from uavlds.evaluation import PolicyOrFactory, episode_seeds
from uavlds.layout import CARGO_BIG, CARGO_SMALL
from uavlds.world import BOX_DELIVERED, World

log = logging.getLogger(__name__)

_LEGEND = (
    "UAV: ▲ free, ● small box, ◆ big box; pads: ○ small, □ big (filled once delivered); "
    "hubs: B big, S small; grey: buildings (top in u); red lines: big-box tethers"
)
_COLORS = (
    "tab:blue",
    "tab:orange",
    "tab:green",
    "tab:red",
    "tab:purple",
    "tab:brown",
    "tab:pink",
    "tab:olive",
)


@dataclass
class Recording:
    """One world's episode: ``pos`` (T+1, N, 3), ``cargo`` and ``partner`` (T+1, N), waiting boxes
    ``big_box``/``small_box`` (T+1, 3) with ``big_present``/``small_present`` (T+1,), pads
    ``small_pads`` (S, 3) / ``big_pads`` (B, 3) and their ``small_done``/``big_done`` (T+1, S|B)."""

    config: WorldConfig
    buildings: np.ndarray
    hubs: np.ndarray
    pos: np.ndarray
    cargo: np.ndarray
    partner: np.ndarray
    big_box: np.ndarray
    big_present: np.ndarray
    small_box: np.ndarray
    small_present: np.ndarray
    small_pads: np.ndarray
    big_pads: np.ndarray
    small_done: np.ndarray
    big_done: np.ndarray
    returns: np.ndarray

    @property
    def steps(self) -> int:
        return len(self.pos) - 1


def record_episode(
    policy: PolicyOrFactory, config: WorldConfig | None = None, seed: int = 0, max_steps: int | None = None
) -> Recording:
    """Run episode 0 of seed ``seed`` (the same world as ``uavlds eval --seed``) and record it."""
    config = config or WorldConfig()
    env = VectorEnv(1, config, seed=seed)
    pol = policy if hasattr(policy, "act") else policy(env)
    world: World = env.world
    world.reset_rows(np.zeros(1, np.int64), episode_seeds(seed, 1))
    s = world.state
    frames: dict[str, list[np.ndarray]] = {
        k: [] for k in ("pos", "cargo", "partner", "bb", "bp", "sb", "sp", "sd", "bd")
    }

    def snap() -> None:
        for key, arr in (
            ("pos", s.pos),
            ("cargo", s.cargo),
            ("partner", s.partner),
            ("bb", s.big_box),
            ("bp", s.big_present),
            ("sb", s.small_box),
            ("sp", s.small_present),
        ):
            frames[key].append(arr[0].copy())
        frames["sd"].append(s.small_status[0] == BOX_DELIVERED)
        frames["bd"].append(s.big_status[0] == BOX_DELIVERED)

    snap()
    returns = np.zeros(world.n_agents)
    limit = config.episode_steps if max_steps is None else min(max_steps, config.episode_steps)
    for _ in range(limit):
        res = world.step(pol.act(world.observe()))
        returns += res.rewards[0]
        snap()
        if res.terminated[0] or res.truncated[0]:
            break
    return Recording(
        config=config,
        buildings=s.buildings[0].copy(),
        hubs=s.hubs[0].copy(),
        pos=np.stack(frames["pos"]),
        cargo=np.stack(frames["cargo"]),
        partner=np.stack(frames["partner"]),
        big_box=np.stack(frames["bb"]),
        big_present=np.stack(frames["bp"]),
        small_box=np.stack(frames["sb"]),
        small_present=np.stack(frames["sp"]),
        small_pads=s.small_dest[0].copy(),
        big_pads=s.big_dest[0].copy(),
        small_done=np.stack(frames["sd"]),
        big_done=np.stack(frames["bd"]),
        returns=returns,
    )


def _figure():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (top, side) = plt.subplots(1, 2, figsize=(13, 6.2), gridspec_kw={"width_ratios": [1, 1]})
    return plt, fig, top, side


def _draw(top, side, rec: Recording, t: int, tethers_every: int = 0) -> None:
    """Draw the state at step ``t`` with tracks up to ``t`` (tethers sampled every k steps if k > 0)."""
    from matplotlib.patches import Rectangle

    cfg = rec.config
    h = cfg.half_extent_u
    for ax in (top, side):
        ax.clear()
    top.set(xlim=(-h, h), ylim=(-h, h), aspect="equal", xlabel="x east (u)", ylabel="y north (u)")
    side.set(xlim=(-h, h), ylim=(0, cfg.ceiling_u), aspect="equal", xlabel="x east (u)", ylabel="z up (u)")
    top.set_title(f"top view, step {t} ({t * cfg.dt_s:.0f} s)")
    side.set_title("side view (x-z)")
    ticks = np.arange(-h, h + 0.01, 1.0)
    top.set_xticks(ticks, minor=True)
    top.set_yticks(ticks, minor=True)
    top.grid(which="minor", color="0.92", lw=0.5)
    side.axhline(cfg.ceiling_u, color="0.5", ls="--", lw=0.8)
    # Buildings.
    for b in rec.buildings:
        top.add_patch(Rectangle((b[0], b[1]), b[3] - b[0], b[4] - b[1], color="0.55", zorder=1))
        top.text(
            (b[0] + b[3]) / 2,
            (b[1] + b[4]) / 2,
            f"{b[5]:.1f}",
            ha="center",
            va="center",
            fontsize=7,
            color="w",
        )
        side.add_patch(Rectangle((b[0], b[2]), b[3] - b[0], b[5] - b[2], color="0.55", alpha=0.6, zorder=1))
    # Hubs and pads.
    for k, (label, color) in enumerate((("B", "darkred"), ("S", "darkgreen"))):
        x, y = rec.hubs[k, :2]
        top.add_patch(Rectangle((x - 0.5, y - 0.5), 1, 1, fill=False, ec=color, lw=2, zorder=2))
        top.text(x, y, label, ha="center", va="center", color=color, fontweight="bold", zorder=2)
        side.plot([x - 0.5, x + 0.5], [0, 0], color=color, lw=4)
    for pads, done, marker, color in (
        (rec.small_pads, rec.small_done[t], "o", "darkgreen"),
        (rec.big_pads, rec.big_done[t], "s", "darkred"),
    ):
        if len(pads):
            top.scatter(
                pads[~done, 0], pads[~done, 1], marker=marker, s=40, facecolor="none", ec=color, zorder=2
            )
            top.scatter(pads[done, 0], pads[done, 1], marker=marker, s=40, color=color, zorder=2)
    # Waiting boxes.
    for box, present, marker, color in (
        (rec.big_box[t], rec.big_present[t], "s", "darkred"),
        (rec.small_box[t], rec.small_present[t], "o", "darkgreen"),
    ):
        if present:
            top.scatter(*box[:2], marker=marker, s=90, color=color, alpha=0.5, zorder=3)
            side.scatter(box[0], box[2], marker=marker, s=90, color=color, alpha=0.5, zorder=3)
    # Tracks, UAVs, tethers.
    for i in range(rec.pos.shape[1]):
        c = _COLORS[i % len(_COLORS)]
        track = rec.pos[: t + 1, i]
        top.plot(track[:, 0], track[:, 1], color=c, lw=0.8, alpha=0.7, zorder=4)
        side.plot(track[:, 0], track[:, 2], color=c, lw=0.8, alpha=0.7, zorder=4)
        marker = {CARGO_SMALL: "o", CARGO_BIG: "D"}.get(int(rec.cargo[t, i]), "^")
        for ax, (a, b) in ((top, (0, 1)), (side, (0, 2))):
            ax.scatter(rec.pos[t, i, a], rec.pos[t, i, b], color=c, marker=marker, s=50, ec="k", zorder=6)
        top.annotate(
            str(i), rec.pos[t, i, :2], xytext=(4, 4), textcoords="offset points", fontsize=8, zorder=6
        )
    sampled = range(0, t + 1, tethers_every) if tethers_every else [t]
    for u in sampled:
        for i, j in enumerate(rec.partner[u]):
            if j > i:
                p, q = rec.pos[u, i], rec.pos[u, j]
                mid = (p + q) / 2
                mid[2] = cfg.hang_height_u(mid[2])
                alpha = 1.0 if u == t else 0.35
                for ax, (a, b) in ((top, (0, 1)), (side, (0, 2))):
                    ax.plot(
                        [p[a], mid[a], q[a]],
                        [p[b], mid[b], q[b]],
                        color="darkred",
                        lw=0.8,
                        alpha=alpha,
                        zorder=5,
                    )
                    ax.scatter(mid[a], mid[b], marker="s", s=25, color="darkred", alpha=alpha, zorder=5)


def _summary(rec: Recording, t: int) -> str:
    small, big = int(rec.small_done[t].sum()), int(rec.big_done[t].sum())
    return (
        f"{t} steps ({t * rec.config.dt_s:.0f} s): {small}/{len(rec.small_pads)} small and "
        f"{big}/{len(rec.big_pads)} big boxes delivered, return {rec.returns.sum():.1f}"
    )


def render_episode(
    policy: PolicyOrFactory,
    out: str | Path,
    config: WorldConfig | None = None,
    seed: int = 0,
    max_steps: int | None = None,
    fps: int = 10,
    max_frames: int = 150,
) -> str:
    """Record an episode and write it as a PNG (the whole episode) or a GIF (an animation).

    Returns a one-line summary of the episode.
    """
    out = Path(out)
    rec = record_episode(policy, config, seed, max_steps)
    plt, fig, top, side = _figure()
    t_end = rec.steps
    if out.suffix.lower() == ".gif":
        from matplotlib.animation import FuncAnimation, PillowWriter

        frames = np.unique(np.linspace(0, t_end, min(max_frames, t_end + 1)).astype(int))
        fig.suptitle(_LEGEND, fontsize=9)
        _draw(top, side, rec, 0)
        fig.tight_layout()
        anim = FuncAnimation(fig, lambda t: _draw(top, side, rec, int(t)), frames=frames)
        anim.save(out, writer=PillowWriter(fps=fps))
    else:
        _draw(top, side, rec, t_end, tethers_every=10)
        fig.suptitle(f"{_summary(rec, t_end)}\n{_LEGEND}", fontsize=10)
        fig.tight_layout()
        fig.savefig(out, dpi=110)
    plt.close(fig)
    log.info("wrote %s", out)
    return _summary(rec, t_end)


def draw_world_rgb(world: World, track: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 picture of world 0 now, with ``track`` (T, N, 3) (PettingZoo's render)."""
    s = world.state
    t = len(track) - 1
    rep = lambda a: np.repeat(a[None], t + 1, axis=0)  # noqa: E731
    rec = Recording(
        config=world.config,
        buildings=s.buildings[0],
        hubs=s.hubs[0],
        pos=np.asarray(track),
        cargo=rep(s.cargo[0]),
        partner=rep(s.partner[0]),
        big_box=rep(s.big_box[0]),
        big_present=rep(s.big_present[0]),
        small_box=rep(s.small_box[0]),
        small_present=rep(s.small_present[0]),
        small_pads=s.small_dest[0],
        big_pads=s.big_dest[0],
        small_done=rep(s.small_status[0] == BOX_DELIVERED),
        big_done=rep(s.big_status[0] == BOX_DELIVERED),
        returns=np.zeros(world.n_agents),
    )
    plt, fig, top, side = _figure()
    _draw(top, side, rec, t)
    fig.tight_layout()
    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return image
