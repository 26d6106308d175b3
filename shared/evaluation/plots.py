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


# ------------------------------------------------------------------------------------------ the report
PRIMITIVE_COLORS = {"jab": "tab:blue", "hook": "tab:orange", "elbow": "tab:green", "shield": "tab:purple",
                    "uppercut": "tab:brown", "punch": "tab:red"}


def plot_confusion(entry: dict, title: str, path: Path) -> Path:
    """Row-normalized confusion (true label × what was said), counts in the cells."""
    conf = entry["confusion"]
    counts = np.array(conf["counts"], dtype=float)
    share = counts / np.maximum(counts.sum(axis=1, keepdims=True), 1)
    fig, ax = plt.subplots(figsize=(1.2 + 0.9 * len(conf["columns"]), 1.0 + 0.6 * len(conf["rows"])))
    ax.imshow(share, cmap="Blues", vmin=0, vmax=1)
    ax.set_xticks(range(len(conf["columns"])), conf["columns"], rotation=30, ha="right")
    ax.set_yticks(range(len(conf["rows"])), conf["rows"])
    for i in range(share.shape[0]):
        for j in range(share.shape[1]):
            ax.text(j, i, f"{share[i, j]:.0%}\n{int(counts[i, j])}", ha="center", va="center", fontsize=7,
                    color="white" if share[i, j] > 0.5 else "black")
    ax.set_xlabel("what the classifiers said (none / one / several)")
    ax.set_ylabel("true label")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_accuracy_vs_n(report: dict, path: Path) -> Path:
    from shared.evaluation.evaluate import TABLE_I

    fig, ax = plt.subplots(figsize=(6.5, 4))
    for k, (name, d) in enumerate(report["datasets"].items()):
        ns = sorted(int(x.split("=")[1]) for x in d["accuracy"])
        acc = [d["accuracy"][f"n={n}"] for n in ns]
        color = f"C{k}"
        ax.plot(ns, [np.nan if a is None else 100 * a for a in acc], "o-", color=color, label=f"{name} (ours)")
        paper = TABLE_I.get(name)
        if paper:
            ax.plot([1, 2], [100 * paper["n=1"], 100 * paper["n=2"]], "x--", color=color, label=f"{name} (paper)")
    if "baseline_dtw" in report:
        ax.axhline(100 * (report["baseline_dtw"]["accuracy"] or 0), color="gray", ls=":", label="DTW baseline, ares held-out")
    ax.set_xlabel("n (time points in the window)")
    ax.set_ylabel("per-frame accuracy (%)")
    ax.set_xticks([1, 2, 4])
    ax.set_title(f"accuracy vs n — {report['model']}", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_accuracy_vs_noise(report: dict, path: Path) -> Path:
    noise = report.get("noise", {})
    ares = report["datasets"].get("ares", {})
    xs = [0.0] + [float(s) for s in noise]
    acc = [ares.get("accuracy", {}).get("n=2")] + [v["accuracy"] for v in noise.values()]
    after = [ares.get("accuracy_after_onset", {}).get("n=2")] + [v["accuracy_after_onset"] for v in noise.values()]
    recall = [None] + [v["recall"] for v in noise.values()]
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for ys, label, style in ((acc, "accuracy", "o-"), (after, "accuracy after onset", "s-"), (recall, "recall (pooled)", "^--")):
        ax.plot(xs, [np.nan if y is None else 100 * y for y in ys], style, label=label)
    ax.set_xlabel("Gaussian joint noise σ (degrees)")
    ax.set_ylabel("%")
    ax.set_title(f"ares set with noise, n = 2 — {report['model']}", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_probability_sample(clip, probabilities: np.ndarray, decisions: np.ndarray, classes, path: Path,
                            seconds: float = 25.0, title: str = "") -> Path:
    """P(C|X) of each classifier over the first ``seconds`` of a clip, its true frames shaded."""
    t = clip.times - clip.times[0]
    keep = t <= seconds
    fig, axes = plt.subplots(len(classes), 1, figsize=(14, 1.2 * len(classes) + 0.8), sharex=True, squeeze=False)
    for k, (ax, c) in enumerate(zip(axes[:, 0], classes)):
        color = PRIMITIVE_COLORS.get(c, "k")
        inside = (clip.labels == c) & keep
        ax.fill_between(t[keep], 0, 1, where=inside[keep], color=color, alpha=0.25, step="mid", label=f"{c} frames")
        ax.plot(t[keep], probabilities[keep, k], color=color, lw=1, label="P(C|X)")
        yes = keep & decisions[:, k]
        ax.plot(t[yes], np.full(int(yes.sum()), 1.08), "|", color="k", ms=3, alpha=0.5)
        ax.set_ylim(-0.05, 1.15)
        ax.set_ylabel(c, fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0, 0].set_title(title or f"{clip.name}: P(C|X) per classifier (line), its labelled frames (shaded), "
                                  "decision yes (ticks)", fontsize=9)
    axes[-1, 0].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def report_plots(result, datasets, out: Path) -> list[Path]:
    """The four plots of one model's report into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    rep = result.report
    paths = []
    if "ares" in rep["datasets"]:
        paths.append(plot_confusion(rep["datasets"]["ares"], f"ares set, n = 2 — {rep['model']}", out / "confusion_ares.png"))
    paths.append(plot_accuracy_vs_n(rep, out / "accuracy_vs_n.png"))
    if rep.get("noise"):
        paths.append(plot_accuracy_vs_noise(rep, out / "accuracy_vs_noise.png"))
    if "ares" in datasets:
        dec = result.series["ares"]["decisions"]
        paths.append(plot_probability_sample(datasets["ares"].clips[0], dec.probabilities[0], dec.decisions[0],
                                             dec.classes, out / "probability_ares.png"))
    if "human_strikes" in datasets:
        dec = result.series["human_strikes"]["decisions"]
        clip = max(datasets["human_strikes"].clips, key=lambda c: (c.labels == "punch").sum())
        i = datasets["human_strikes"].clips.index(clip)
        paths.append(plot_probability_sample(clip, dec.probabilities[i], dec.decisions[i], dec.classes,
                                             out / "probability_human_strikes.png", seconds=clip.times[-1]))
    return paths
