"""The evaluation's datasets, every frame labelled, cached under ``.cache/eval/`` by content.

| name | what | labels |
|---|---|---|
| ``ares`` | the simulated robot performing random primitives over the bus (:mod:`.ares_dataset`) | primitive from ``started`` to ``finished``, else ``none`` |
| ``animations`` | Bandai-Namco dataset-1 clips other than punch, kick and slash | all ``none`` |
| ``mocap`` | CMU clips other than 02_05 and 135_06 (the ASF/AMC trials and the BVH-only 01_03) | all ``none`` |
| ``human_strikes`` | the Bandai-Namco punches, CMU 02_05, CMU 135_06, Boxing_Toes | ``punch`` inside the committed segments (``models/primitives/segments/human_strikes/``), else ``none`` |
| user | ``negatives(glob)`` (all ``none``) or ``positives(SEGMENTS.json)`` | as above |

Human clips (read from ``$ARES_MOCAP_DIR`` or ``../shared/mocap``, or any folder given) are retargeted to Ares joint space (``shared.mocap``) at the file's own frame rate,
times in seconds from the clip's first frame. The cgspeed CMU BVH's added T-pose (its frame 0,
the map's rest frame) is left out: it is not part of the motion.

Usage::

    ds = load_dataset("ares", seed=0, movements=400)
    ds.frames, ds.times, ds.labels          # (T, 132) rad, (T,) s, (T,) str — every clip concatenated
    for clip in ds.clips: clip.frames, clip.times, clip.labels, clip.movements
    ds = load_dataset("human_strikes", mocap_root="../shared/mocap", quick=True)
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from shared import ares
from shared.evaluation import ares_dataset
from shared.evaluation.cache import (DEFAULT_CACHE_DIR, REPO, content_key, file_digest, read_entry, source_digest,
                                     write_entry)
from shared.evaluation.labels import LABEL_DTYPE, NONE, Movement, check_disjoint, label_frames
from shared.evaluation.progress import SILENT, Progress
from shared.mocap import MOCAP_DIR_ENV, mocap_dir, read_motion
from shared.mocap.retarget import Retargeter
from shared.mocap.segments import SegmentFile
from shared.mocap.skeletons import SKELETONS_DIR, resolve_map
from shared.primitive import PRIMITIVES_DIR

log = logging.getLogger("ares.eval.datasets")

HUMAN_STRIKES_DIR = PRIMITIVES_DIR / "segments" / "human_strikes"
STRIKE_CONTENTS = ("punch", "kick", "slash")  # Bandai-Namco contents left out of "animations"
STRIKE_TRIALS = ("02_05", "135_06")  # CMU trials left out of "mocap"
#: --quick subsets: a few short clips of each dataset.
QUICK_ANIMATIONS = ("dataset-1_walk_normal_001.bvh", "dataset-1_bow_normal_001.bvh")
QUICK_MOCAP = ("09_06.amc", "02_03.amc")
QUICK_STRIKES = ("dataset-1_punch_normal_002", "02_05")
RETARGET_SOURCES = ["shared/mocap", "shared/robot.py", "shared/evaluation/datasets.py"]
BUILTIN = ("ares", "animations", "mocap", "human_strikes")


class DatasetError(ValueError):
    """A dataset that cannot be built (missing files, bad segments); the message says which."""


@dataclass
class Clip:
    """One labelled stream: a recorded robot run or one mocap file."""

    name: str
    frames: np.ndarray  # (T, 132) rad, shared.ares.DOF_NAMES order
    times: np.ndarray  # (T,) s, non-decreasing
    labels: np.ndarray  # (T,) str: a primitive / class name or "none"
    movements: list[Movement] = field(default_factory=list)
    actor: str = ""
    source: str = ""
    #: start indices of the units counted by "share of clips with a false positive" (default: the clip)
    parts: np.ndarray | None = None

    def __post_init__(self) -> None:
        T = self.frames.shape[0]
        if self.frames.shape != (T, ares.DOF_COUNT) or self.times.shape != (T,) or self.labels.shape != (T,):
            raise DatasetError(f"clip {self.name}: frames {self.frames.shape}, times {self.times.shape}, "
                               f"labels {self.labels.shape} do not agree")

    def __len__(self) -> int:
        return int(self.times.shape[0])

    def part_starts(self) -> np.ndarray:
        return np.array([0]) if self.parts is None else np.asarray(self.parts, dtype=np.int64)


@dataclass
class Dataset:
    name: str
    clips: list[Clip]
    info: dict = field(default_factory=dict)

    @property
    def frames(self) -> np.ndarray:
        return np.concatenate([c.frames for c in self.clips]) if self.clips else np.zeros((0, ares.DOF_COUNT))

    @property
    def times(self) -> np.ndarray:
        return np.concatenate([c.times for c in self.clips]) if self.clips else np.zeros(0)

    @property
    def labels(self) -> np.ndarray:
        return np.concatenate([c.labels for c in self.clips]) if self.clips else np.zeros(0, LABEL_DTYPE)

    @property
    def frame_count(self) -> int:
        return sum(len(c) for c in self.clips)

    def with_noise(self, sigma_deg: float, seed: int = 0) -> Dataset:
        """The same clips with i.i.d. Gaussian noise of ``sigma_deg`` on every joint angle (seeded)."""
        rng = np.random.default_rng([seed, int(round(sigma_deg * 1000))])
        sigma = np.radians(sigma_deg)
        clips = [Clip(c.name, c.frames + rng.normal(0.0, sigma, c.frames.shape), c.times, c.labels, c.movements,
                      c.actor, c.source, c.parts) for c in self.clips]
        return Dataset(f"{self.name}+noise{sigma_deg:g}", clips, {**self.info, "noise_deg": sigma_deg, "noise_seed": seed})


# ------------------------------------------------------------------------------------------ entry
def load_dataset(name: str, *, quick: bool = False, mocap_root: str | Path | None = None,
                 cache_dir: str | Path | None = None, progress: Progress = SILENT, **options) -> Dataset:
    """A built-in dataset by name (see the module docstring). ``ares`` takes ``seed``,
    ``movements`` (default 400, ``quick``: 6) and the other :class:`AresSpec` fields; the human
    datasets take ``quick`` (a few short clips)."""
    cache_dir = Path(cache_dir) if cache_dir is not None else DEFAULT_CACHE_DIR
    if name == "ares":
        options.setdefault("movements", 6 if quick else 400)
        return load_ares(ares_dataset.AresSpec(**options), cache_dir=cache_dir, progress=progress)
    if options:
        raise TypeError(f"dataset {name!r} takes no options {sorted(options)}")
    root = resolve_mocap_root(mocap_root)
    if name == "animations":
        files = [p for p in sorted((root / "bandai-namco-1").glob("*.bvh"))
                 if p.name.split("_")[1] not in STRIKE_CONTENTS]
        files = _pick(files, QUICK_ANIMATIONS, quick, root / "bandai-namco-1")
        return negatives("animations", files, cache_dir=cache_dir, progress=progress, actor="bandai-namco")
    if name == "mocap":
        files = [p for p in sorted((root / "cmu" / "asfamc").glob("*.amc")) if p.stem not in STRIKE_TRIALS]
        amc_stems = {p.stem for p in files}
        files += [p for p in sorted((root / "cmu" / "bvh").glob("*.bvh")) if p.stem not in amc_stems]
        files = _pick(files, QUICK_MOCAP, quick, root / "cmu")
        return negatives("mocap", files, cache_dir=cache_dir, progress=progress)
    if name == "human_strikes":
        specs = sorted(HUMAN_STRIKES_DIR.glob("*.json"))
        if not specs:
            raise DatasetError(f"no segment files in {HUMAN_STRIKES_DIR}")
        if quick:
            specs = [p for p in specs if p.stem in QUICK_STRIKES]
        return positives("human_strikes", specs, mocap_root=root, cache_dir=cache_dir, progress=progress)
    raise DatasetError(f"unknown dataset {name!r}; built in: {', '.join(BUILTIN)} "
                       "(or your own with negatives(GLOB) / positives(SEGMENTS.json))")


def resolve_mocap_root(mocap_root: str | Path | None = None) -> Path:
    """The mocap folder: the argument, else ``shared.mocap.mocap_dir()`` (``$ARES_MOCAP_DIR``, else
    ``../shared/mocap``); it must exist."""
    root = Path(mocap_root) if mocap_root else mocap_dir()
    if not root.is_dir():
        raise DatasetError(f"mocap folder {root} not found: pass --mocap-root DIR (or set {MOCAP_DIR_ENV}) "
                           "to the folder holding bandai-namco-1/, cmu/ and other/")
    return root


def _pick(files: list[Path], quick_names: Sequence[str], quick: bool, where: Path) -> list[Path]:
    if not files:
        raise DatasetError(f"no mocap files found under {where}")
    if not quick:
        return files
    picked = [p for p in files if p.name in quick_names]
    if not picked:
        raise DatasetError(f"none of the quick clips {list(quick_names)} is under {where}")
    return picked


# ------------------------------------------------------------------------------------------ ares
def load_ares(spec: ares_dataset.AresSpec, *, cache_dir: Path = DEFAULT_CACHE_DIR,
              progress: Progress = SILENT) -> Dataset:
    """The ``ares`` dataset for ``spec``: from the cache, else generated over the bus and cached."""
    prim_files = [PRIMITIVES_DIR / f"{p}.json" for p in spec.primitives]
    key = content_key("ares", spec.as_dict(), [file_digest(REPO / f) for f in ares_dataset.MODEL_FILES],
                      [file_digest(p) for p in prim_files], source_digest(ares_dataset.SOURCES), mujoco.__version__)
    cached = read_entry(cache_dir, "ares", key)
    if cached is None:
        run = ares_dataset.generate(spec, progress=progress, log_dir=cache_dir / "logs" / key[:12])
        table = [{"id": m.id, "label": m.label, "start": m.start, "end": m.end, "completed": m.completed}
                 for m in run.movements]
        plan = [r.model_dump(mode="json") for r in run.requests]
        meta = {"spec": spec.as_dict(), "wall_s": run.wall_s, "sim_s": run.sim_s, **run.stats}
        write_entry(cache_dir, "ares", key, frames=run.frames, times=run.times, labels=run.labels,
                    movements=np.array(json.dumps(table)), plan=np.array(json.dumps(plan)),
                    meta=np.array(json.dumps(meta)))
        cached = read_entry(cache_dir, "ares", key)
        if cached is None:
            raise DatasetError(f"could not read back the ares dataset just written to {cache_dir}")
    movements = [Movement(**m) for m in json.loads(str(cached["movements"]))]
    times = cached["times"]
    starts = np.searchsorted(times, [m.start - 1e-6 for m in movements])
    parts = np.unique(np.concatenate([[0], starts]))  # each movement with its return and the next rest
    clip = Clip("ares", cached["frames"], times, cached["labels"].astype(LABEL_DTYPE), movements, actor="ares",
                source=f"seed {spec.seed}, {spec.movements} movements", parts=parts)
    return Dataset("ares", [clip], {"key": key, **json.loads(str(cached["meta"])),
                                    "plan": json.loads(str(cached["plan"]))})


# ------------------------------------------------------------------------------------------ human
@dataclass
class RetargetedClip:
    q: np.ndarray
    times: np.ndarray
    frames: np.ndarray  # file frame numbers
    frame_time: float


def retarget_file(path: Path, *, skeleton: str | None = None, cache_dir: Path = DEFAULT_CACHE_DIR,
                  retargeter: Retargeter | None = None) -> RetargetedClip:
    """A mocap file in Ares joint space at its own rate (cached by the file's, its skeleton's and
    the maps' content and the retargeting code)."""
    inputs = [file_digest(path)]
    if path.suffix.lower() == ".amc":
        from shared.mocap import find_asf

        inputs.append(file_digest(find_asf(path)))
    maps = [file_digest(p) for p in sorted(SKELETONS_DIR.glob("*.json"))]
    if skeleton is not None and Path(skeleton).is_file():
        maps.append(file_digest(skeleton))
    key = content_key("retarget", inputs, skeleton, maps, source_digest(RETARGET_SOURCES),
                      file_digest(REPO / "models" / "robots" / "ares.xml"))
    cached = read_entry(cache_dir, "clips", key)
    if cached is None:
        motion = read_motion(path)
        smap = resolve_map(skeleton, motion)
        start = smap.rest.frame + 1 if smap.rest.pose == "frame" and smap.rest.frame == 0 else 0
        result = (retargeter or Retargeter())(motion, smap, quality=False, start=start)
        write_entry(cache_dir, "clips", key, q=result.q, times=result.times, frames=result.frames,
                    frame_time=np.array(motion.frame_time))
        cached = read_entry(cache_dir, "clips", key)
    return RetargetedClip(cached["q"], cached["times"], cached["frames"], float(cached["frame_time"]))


def _actor_of(path: Path) -> str:
    if path.name.startswith("dataset-1_"):
        return "bandai-namco"
    if path.suffix.lower() == ".amc" or path.parent.name == "bvh":
        return f"cmu-{path.stem.split('_')[0]}"
    return path.stem.lower()


def negatives(name: str, files: Sequence[str | Path] | str, *, skeleton: str | None = None,
              cache_dir: Path = DEFAULT_CACHE_DIR, progress: Progress = SILENT, actor: str | None = None) -> Dataset:
    """A dataset of mocap clips in which every frame is ``none`` (files: paths or one glob pattern)."""
    paths = _expand(files)
    rt = Retargeter()
    clips = []
    with progress.task(f"{name}: retargeting {len(paths)} clips", total=len(paths)) as advance:
        for p in paths:
            r = retarget_file(p, skeleton=skeleton, cache_dir=cache_dir, retargeter=rt)
            clips.append(Clip(p.stem, r.q, r.times, np.full(len(r.times), NONE, dtype=LABEL_DTYPE),
                              actor=actor or _actor_of(p), source=str(p)))
            advance()
    return Dataset(name, clips, {"files": [str(p) for p in paths]})


def positives(name: str, segment_files: Sequence[str | Path], *, mocap_root: str | Path | None = None,
              cache_dir: Path = DEFAULT_CACHE_DIR, progress: Progress = SILENT) -> Dataset:
    """A dataset from segment files (``shared.mocap.segments`` format): every file they name is a
    clip; frames inside a segment carry the file's ``name`` (e.g. ``punch``) and the segment's
    hand, every other frame ``none``. Relative paths are under ``mocap_root``."""
    root = resolve_mocap_root(mocap_root)
    by_file: dict[Path, list[tuple[SegmentFile, int]]] = {}
    specs = [SegmentFile.load(p) for p in segment_files]
    for spec in specs:
        for i, seg in enumerate(spec.segments):
            path = Path(seg.file) if Path(seg.file).is_absolute() else root / seg.file
            by_file.setdefault(path, []).append((spec, i))
    rt = Retargeter()
    clips = []
    with progress.task(f"{name}: retargeting {len(by_file)} clips", total=len(by_file)) as advance:
        for path, segs in by_file.items():
            if not path.is_file():
                raise DatasetError(f"{path}: mocap file named by {segment_files} not found")
            skeletons = {spec.segments[i].skeleton for spec, i in segs}
            if len(skeletons) > 1:
                raise DatasetError(f"{path}: segments name different skeleton maps {sorted(map(str, skeletons))}")
            r = retarget_file(path, skeleton=skeletons.pop(), cache_dir=cache_dir, retargeter=rt)
            movements = []
            first = int(r.frames[0]) if len(r.frames) else 0
            for spec, i in segs:
                seg = spec.segments[i]
                if not (r.frames[0] <= seg.start < seg.end <= r.frames[-1]):
                    raise DatasetError(f"{path.name}: segment {i} frames {seg.start}..{seg.end} outside the "
                                       f"clip's {r.frames[0]}..{r.frames[-1]}")
                movements.append(Movement(spec.name, (seg.start - first) * r.frame_time, (seg.end - first) * r.frame_time,
                                          id=f"{path.stem}:{seg.start}-{seg.end}", hand=spec.hand(seg)))
            movements.sort(key=lambda m: m.start)
            check_disjoint(movements)
            actors = {spec.actor for spec, _ in segs if spec.actor}
            clips.append(Clip(path.stem, r.q, r.times, label_frames(r.times, movements), movements,
                              actor=actors.pop() if len(actors) == 1 else _actor_of(path), source=str(path)))
            advance()
    return Dataset(name, clips, {"segment_files": [str(p) for p in segment_files]})


def _expand(files: Sequence[str | Path] | str) -> list[Path]:
    if isinstance(files, (str, Path)):
        pattern = str(files)
        base = Path(pattern)
        # a glob: split off the non-wildcard directory and match below it (** allowed)
        parts = base.parts
        cut = next((i for i, part in enumerate(parts) if any(ch in part for ch in "*?[")), len(parts))
        root = Path(*parts[:cut]) if cut else Path(".")
        rest = "/".join(parts[cut:])
        paths = sorted(root.glob(rest)) if rest else ([root] if root.is_file() else [])
        paths = [p for p in paths if p.suffix.lower() in (".bvh", ".amc")]
        if not paths:
            raise DatasetError(f"no .bvh or .amc files match {pattern!r}")
        return paths
    paths = [Path(p) for p in files]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise DatasetError(f"mocap files not found: {missing[:3]}")
    return paths


__all__ = ["BUILTIN", "Clip", "Dataset", "DatasetError", "load_dataset", "negatives", "positives", "resolve_mocap_root",
           "retarget_file"]
