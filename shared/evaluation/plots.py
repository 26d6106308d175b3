"""PNG plots of the evaluation (matplotlib, Agg backend) and the strike-segment checks."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

HAND_COLORS = {"left": "tab:blue", "right": "tab:red"}
# Ares stick figure: chains of bodies drawn as lines
CHAINS = [["pelvis", "spine_01", "spine_12", "spine_24", "neck", "head"],
          ["spine_24", "l_clavicle", "l_shoulder", "l_elbow", "l_wrist"],
          ["spine_24", "r_clavicle", "r_shoulder", "r_elbow", "r_wrist"],
          ["pelvis", "l_hip", "l_knee", "l_ankle"], ["pelvis", "r_hip", "r_knee", "r_ankle"]]


def _stick(ax, robot, q, view: str, alpha: float = 1.0, color: str = "k") -> None:
    xpos, _ = robot.body_frames(q)
    a, b = (0, 2) if view == "side" else (1, 2)
    for chain in CHAINS:
        pts = np.array([xpos[robot.model.body(n).id] for n in chain])
        ax.plot(pts[:, a], pts[:, b], color=color, alpha=alpha, lw=2)
    for side, col in (("l", HAND_COLORS["left"]), ("r", HAND_COLORS["right"])):
        f = robot.site_position(f"{side}_fist", q)
        ax.plot([f[a]], [f[b]], "o", color=col, alpha=alpha, ms=6)
    ax.set_aspect("equal")
    ax.set_xlim(-0.9, 0.9)
    ax.set_ylim(0.7, 1.9)


def render_strikes(results, out: Path, robot, figures_per_clip: int = 3) -> list[Path]:
    """d(t) with the found segments per clip, and stick figures at a few onsets / extensions."""
    out.mkdir(parents=True, exist_ok=True)
    written = []
    fig, axes = plt.subplots(len(results), 1, figsize=(18, 2.8 * len(results)), squeeze=False)
    for ax, (clip, r, tracks, punches) in zip(axes[:, 0], results):
        for hand, track in tracks.items():
            ax.plot(r.frames, track.distance, color=HAND_COLORS[hand], lw=1, label=f"{hand} fist-shoulder (m)")
        for p in punches:
            ax.axvspan(r.frames[p.start], r.frames[p.end], color=HAND_COLORS[p.hand], alpha=0.25)
        ax.set_title(f"{clip.file}: {len(punches)} punches (shaded: onset to full extension)", fontsize=9)
        ax.set_xlim(r.frames[0], r.frames[-1])
        ax.set_ylim(0.1, 0.7)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize=7)
    axes[-1, 0].set_xlabel("file frame")
    fig.tight_layout()
    path = out / "strikes_distance.png"
    fig.savefig(path, dpi=70)
    plt.close(fig)
    written.append(path)
    for clip, r, tracks, punches in results:
        if not punches:
            continue
        pick = [punches[i] for i in np.linspace(0, len(punches) - 1, min(figures_per_clip, len(punches))).astype(int)]
        fig, axes = plt.subplots(2, len(pick), figsize=(3.2 * len(pick), 6), squeeze=False)
        for k, p in enumerate(pick):
            for row, view in enumerate(("side", "front")):
                ax = axes[row, k]
                _stick(ax, robot, r.q[p.start], view, alpha=0.35, color="gray")
                _stick(ax, robot, r.q[p.end], view, color=HAND_COLORS[p.hand])
                ax.set_title(f"{p.hand} {r.frames[p.start]}-{r.frames[p.end]} ({view})", fontsize=8)
                ax.tick_params(labelsize=6)
        fig.suptitle(f"{Path(clip.file).name}: gray = onset, colour = full extension", fontsize=9)
        fig.tight_layout()
        path = out / f"strikes_{Path(clip.file).stem}.png"
        fig.savefig(path, dpi=70)
        plt.close(fig)
        written.append(path)
    return written


def strikes_to_rerun(results, path: Path, robot) -> Path:
    """The clips as Ares joint angles with the segments as a scalar track, in one .rrd file."""
    import rerun as rr

    rec = rr.RecordingStream("ares_human_strikes")
    path.parent.mkdir(parents=True, exist_ok=True)
    rec.save(str(path))
    for clip, r, tracks, punches in results:
        name = Path(clip.file).stem
        inside = np.zeros(len(r.frames))
        for p in punches:
            inside[p.start:p.end + 1] = 1.0 if p.hand == "right" else -1.0
        for i in range(len(r.frames)):
            rec.set_time("time", duration=float(r.times[i]))
            xpos, _ = robot.body_frames(r.q[i])
            strips = [np.array([xpos[robot.model.body(n).id] for n in chain]) for chain in CHAINS]
            rec.log(f"{name}/ares", rr.LineStrips3D(strips))
            rec.log(f"{name}/punch", rr.Scalars(inside[i]))
            for hand, track in tracks.items():
                rec.log(f"{name}/fist_shoulder_m/{hand}", rr.Scalars(track.distance[i]))
    return path
