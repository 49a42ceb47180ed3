"""The figures of episode 0: top view and 3-D view, simulated tracks solid, kinematic dashed."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def plot_episode(rec: Any, track: np.ndarray, name: str, out: Path) -> tuple[Path, Path]:
    """Top view and 3-D view of episode 0: ``track`` (T, N, 3) solid, the kinematic ``rec`` dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch, Rectangle

    cfg = rec.config
    h = cfg.half_extent_u
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    n = rec.pos.shape[1]
    top_path, path_3d = out / "top_view.png", out / "trajectory_3d.png"

    fig, ax = plt.subplots(figsize=(9.5, 7))
    ax.set(xlim=(-h, h), ylim=(-h, h), aspect="equal", xlabel="x east (u)", ylabel="y north (u)")
    ax.set_title(f"episode 0: {name} (solid) vs kinematic (dashed)")
    for b in rec.buildings:
        ax.add_patch(Rectangle((b[0], b[1]), b[3] - b[0], b[4] - b[1], color="0.6", zorder=1))
    for k, (label, color) in enumerate((("B", "darkred"), ("S", "darkgreen"))):
        x, y = rec.hubs[k, :2]
        ax.add_patch(Rectangle((x - 0.5, y - 0.5), 1, 1, fill=False, ec=color, lw=2, zorder=2))
        ax.text(x, y, label, ha="center", va="center", color=color, fontweight="bold")
    for pads, marker, color in ((rec.small_pads, "o", "darkgreen"), (rec.big_pads, "s", "darkred")):
        if len(pads):
            ax.scatter(pads[:, 0], pads[:, 1], marker=marker, s=30, facecolor="none", ec=color, zorder=2)
    for i in range(n):
        c = colors[i % len(colors)]
        ax.plot(rec.pos[:, i, 0], rec.pos[:, i, 1], "--", color=c, lw=0.8, alpha=0.6)
        if len(track):
            ax.plot(track[:, i, 0], track[:, i, 1], color=c, lw=1.2, label=f"UAV {i}")
            ax.scatter(*track[0, i, :2], color=c, marker="^", s=40, ec="k", zorder=5)
    keys = [  # what the markers mean
        Patch(color="0.6", label="building"),
        Patch(fill=False, ec="darkred", lw=2, label="B: big-box hub"),
        Patch(fill=False, ec="darkgreen", lw=2, label="S: small-box hub"),
        Line2D([], [], ls="none", marker="o", mfc="none", mec="darkgreen", label="small-box pad"),
        Line2D([], [], ls="none", marker="s", mfc="none", mec="darkred", label="big-box pad"),
        Line2D([], [], ls="none", marker="^", mfc="0.7", mec="k", label="start (running phase)"),
        Line2D([], [], ls="--", color="0.4", lw=0.8, label="kinematic run"),
    ]
    uavs, _ = ax.get_legend_handles_labels()
    ax.legend(handles=uavs + keys, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)
    fig.tight_layout()
    fig.savefig(top_path, dpi=110)
    plt.close(fig)

    fig = plt.figure(figsize=(8, 7))
    ax3 = fig.add_subplot(projection="3d")
    ax3.set(xlim=(-h, h), ylim=(-h, h), zlim=(0, cfg.ceiling_u))
    ax3.set(xlabel="x east (u)", ylabel="y north (u)", zlabel="z up (u)")
    ax3.set_title(f"episode 0: {name} (solid) vs kinematic (dashed)")
    for b in rec.buildings:
        ax3.bar3d(b[0], b[1], b[2], b[3] - b[0], b[4] - b[1], b[5] - b[2], color="0.6", alpha=0.5)
    for i in range(n):
        c = colors[i % len(colors)]
        ax3.plot(rec.pos[:, i, 0], rec.pos[:, i, 1], rec.pos[:, i, 2], "--", color=c, lw=0.8, alpha=0.6)
        if len(track):
            ax3.plot(track[:, i, 0], track[:, i, 1], track[:, i, 2], color=c, lw=1.2, label=f"UAV {i}")
    ax3.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path_3d, dpi=110)
    plt.close(fig)
    return top_path, path_3d
