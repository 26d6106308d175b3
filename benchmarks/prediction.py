"""Benchmark of prediction and imitation (issue 15) on the robot's physical movements and on human punches.

1. **Robot movements**: the evaluation's ``ares`` dataset (``shared.evaluation``, issue 16): random
   primitives, mixing parameters uniform in the box the exemplars span, durations uniform between
   the primitive's shortest and longest exemplar, rests at the guard; ``ares controller`` and
   ``ares sim --lockstep`` (physics on) over the bus, labelled from the controller's events, cached
   under ``.cache/eval`` by content (``--seed``, ``--movements``).
2. **Recognition** by the §V classifiers (``make_recognizer("paper", n=2)``), whose yes decisions
   start the predictor's tracks, frame by frame in stream order (a result follows its frame).
3. **Prediction** by the service's own objects (``services.predictor.main.build_predictor``), each
   frame through the service's handler path: binary decode, update, JSON encode of the messages.
4. **Imitation**: the imitator's planner on the final predictions (the grace period on the stream
   clock); every chosen request is performed with physics on by the simulator's physics and the
   controller stepped in lockstep in this process (``shared.control.lockstep``: the same semantics
   as ``ares sim --lockstep``, a command acting from the tick after the state it answers).
5. **Human punches** (the Bandai-Namco right straight punches, ``$ARES_MOCAP_DIR`` or
   ``../shared/mocap``): the clip as ``ares replay`` publishes it (30 fps), the human-fitted
   punch's classifier and prediction, imitation with the robot's punch (``models/primitives/punch.json``).

Keys of the JSON object (the last line printed):

* ``benchmark``: "prediction"; ``quick``: true for ``--quick`` (6 movements: a smoke test).
* ``movements``: robot movements performed; ``generator``, ``recognizer``: what made the movements
  (with the dataset's cache key) and what recognized them.
* ``end_error_cm``: at ``25``, ``50`` and ``75`` % of each movement (its started/finished events),
  the distance between the effector end position of the newest prediction of the true primitive
  and where the effector really ended (FK of the simulated state at ``finished``), median over
  movements; ``end_error_cm_p90`` the 90th percentile.
* ``predicted_fraction``: per progress, the fraction of movements that had a prediction by then.
* ``param_error``: the final fit against what the controller did: ``adverbs_m_median`` and
  ``adverbs_m_p90`` (max |Δ| over the interpolated adverbs y, z against the requested params; the
  exemplars span no depth, so x is the exemplars' one value), ``duration_s_median`` and
  ``start_s_median`` (against the started/finished events), ``movements_without_final``, ``what``.
* ``imitation_end_error_cm_median``: the effector's end in the copy against the original's, median.
* ``imitation``: ``copies``, ``of_movements``, ``right_primitive`` (copies of the true primitive),
  ``end_error_cm_p90``, ``not_imitated``, ``rejected``, ``not_a_performed_movement``.
* ``update_us``: median wall time of one update on the service's path (a frame's decode, the fit,
  the trajectory, FK, the messages and their JSON, shared among the updates of that frame);
  ``update_us_p99``; ``update_cpu_us`` its median CPU time (this thread); ``track_start_us_median``
  the first update of a track (the coarse search); ``updates``: how many.
* ``human_punch``: ``clip``, ``fps``, ``punches_in_clip``, ``movements_predicted_to_the_end``,
  ``imitated``, ``not_imitated``, ``rejected`` (reasons), ``fist_path_distance_cm_mean`` (robot
  punch vs the retargeted human's fist, both time-normalized over the movement: human by its fitted
  start and duration, robot from started to finished), ``fist_end_distance_cm_median``,
  ``fist_end_relative_to_shoulder_cm_median``, ``robot_short_of_its_target_cm_median`` (the
  robot's fist at ``finished`` against the target it was asked for), ``end_error_cm_at_50_percent_median``
  (the prediction at half of each true punch against its end; optimistic: the primitive was
  fitted on these punches), ``update_us``, ``what``; or ``skipped`` without the clip.
* ``load_average_1min``: ``before`` and ``after``; ``wall_s``: ``generate`` and ``total``.
* ``targets``, ``met``: ``end_error_cm_50`` ≤ 3, ``end_error_cm_75`` ≤ 1,
  ``imitation_end_error_cm_median`` ≤ 2, ``update_us`` ≤ 200.

Run: ``.venv/bin/python benchmarks/prediction.py [--movements 120] [--seed 0] [--quick]``
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
os.environ.setdefault("NUMBA_CACHE_DIR", str(REPO / ".cache" / "numba"))

from shared import ares  # noqa: E402
from shared.codec import JointState, encode_joint_state, encode_message  # noqa: E402
from shared.control.lockstep import LockstepRobot  # noqa: E402
from shared.messages import PerformRequest, Prediction  # noqa: E402
from shared.mocap import mocap_dir  # noqa: E402
from shared.prediction.imitation import ImitationPlanner, PrimitiveRanges  # noqa: E402
from shared.primitive import PRIMITIVES_DIR, Primitive  # noqa: E402
from shared.recognition.recognizer import make_recognizer, select_columns  # noqa: E402
from shared.robot import Robot  # noqa: E402
from shared.streams import LayoutMapper, decode_single  # noqa: E402
from services.controller.main import ControllerConfig, build_controller  # noqa: E402
from services.predictor.main import PredictorConfig, build_predictor  # noqa: E402

NAMES = ares.PRIMITIVES
RATE = 100.0
PROGRESS = (25, 50, 75)
PUNCH_CLIP = "bandai-namco-1/dataset-1_punch_normal_002.bvh"
HUMAN_PUNCH = PRIMITIVES_DIR / "segments" / "punch.primitive.json"
TARGETS = {"end_error_cm_50": 3.0, "end_error_cm_75": 1.0, "imitation_end_error_cm_median": 2.0, "update_us": 200.0}


# ------------------------------------------------------------------------------ 1. the robot moves
def robot_movements(count: int, seed: int):
    """The evaluation's ares dataset: (times, frames, movements, requests by id, cache key)."""
    from shared.evaluation.datasets import load_dataset

    ds = load_dataset("ares", seed=seed, movements=count)
    clip = ds.clips[0]
    requests = {r["id"]: PerformRequest(**r) for r in ds.info["plan"]}
    return clip.times, clip.frames, clip.movements, requests, ds.info["key"]


# ------------------------------------------------------------------------------ 2.+3. recognize and predict
def predict_stream(times: np.ndarray, frames: np.ndarray, primitives: list[Primitive], predictor, source: str,
                   stream: str) -> tuple[list[Prediction], list[float], list[float], list[float]]:
    """Feed a stream frame by frame: the classifiers' results (a result follows its frame), and
    each frame as the predictor service handles it (binary decode, update, JSON encode)."""
    recognizer = make_recognizer("paper", primitives, n=2)
    out = recognizer.batch(frames[:, select_columns(recognizer.dof_names, ares.DOF_NAMES)], times)
    mapper = LayoutMapper(ares.DOF_NAMES)
    payloads = [encode_joint_state(JointState(ares.DOF_NAMES, q, stamp=float(t), seq=k, stream=stream),
                                   names_inline=k == 0) for k, (t, q) in enumerate(zip(times, frames))]
    messages: list[Prediction] = []
    update_wall, update_cpu, first_wall = [], [], []
    tracking: set[tuple[str, int]] = set()
    for k, payload in enumerate(payloads):
        w0, c0 = time.perf_counter(), time.thread_time()
        seq, stamp, q = decode_single(payload, mapper)
        produced = predictor.on_frame(source, stream, seq, stamp, q)
        for m in produced:
            encode_message(m)
        wall, cpu = time.perf_counter() - w0, time.thread_time() - c0
        for m in produced:  # a frame's cost shared by the updates it made
            key = (m.primitive, m.movement)
            (update_wall if key in tracking else first_wall).append(1e6 * wall / len(produced))
            if key in tracking:
                update_cpu.append(1e6 * cpu / len(produced))
            tracking.add(key)
        messages += produced
        for i, name in enumerate(recognizer.primitives):
            predictor.on_recognition(source, stream, name, float(times[k]), bool(out.decision[k, i]),
                                     float(out.phase[k, i]))
    return messages, update_wall, update_cpu, first_wall


def newest(messages: list[Prediction], primitive: str, since: float, until: float) -> Prediction | None:
    found = [m for m in messages if m.primitive == primitive and since <= m.stamp <= until + 1e-9]
    return found[-1] if found else None


def robot_figures(times, frames, movements, requests, messages, primitives, kin: Robot) -> tuple[dict, list[tuple]]:
    errors = {p: [] for p in PROGRESS}
    missing = {p: 0 for p in PROGRESS}
    adverb, duration, start, finals_missing = [], [], [], 0
    truth = []
    for mv in movements:
        request = requests[mv.id]
        k = int(np.argmin(np.abs(times - mv.end)))
        end = kin.site_position(primitives[mv.label].effector, frames[k])
        actual = mv.end - mv.start
        truth.append((mv, end))
        for progress in PROGRESS:
            m = newest(messages, mv.label, mv.start - 0.2, mv.start + progress / 100 * actual)
            if m is None or m.end_position is None:
                missing[progress] += 1
            else:
                errors[progress].append(100 * float(np.linalg.norm(np.array(m.end_position) - end)))
        finals = [m for m in messages if m.final and m.primitive == mv.label and mv.start - 0.2 <= m.stamp <= mv.end + 0.3]
        if not finals:
            finals_missing += 1
            continue
        f = finals[0]
        adverb.append(float(np.abs(np.array(f.params[1:]) - request.params[1:]).max()))
        duration.append(abs(f.duration_s - actual))
        start.append(abs(f.start_time - mv.start))
    n = len(movements)
    figures = {
        "end_error_cm": {str(p): round(float(np.median(e)), 3) if e else None for p, e in errors.items()},
        "end_error_cm_p90": {str(p): round(float(np.percentile(e, 90)), 3) if e else None for p, e in errors.items()},
        "predicted_fraction": {str(p): round(1 - missing[p] / n, 3) for p in PROGRESS},
        "param_error": {
            "adverbs_m_median": round(float(np.median(adverb)), 5) if adverb else None,
            "adverbs_m_p90": round(float(np.percentile(adverb, 90)), 5) if adverb else None,
            "duration_s_median": round(float(np.median(duration)), 4) if duration else None,
            "start_s_median": round(float(np.median(start)), 4) if start else None,
            "movements_without_final": finals_missing,
            "what": "final fit vs the controller: interpolated adverbs (max |Δ| over y, z) vs the requested params; "
                    "duration and start vs the started/finished events",
        },
    }
    return figures, truth


# ------------------------------------------------------------------------------ 4. imitation
def imitate(messages: list[Prediction], primitives_for_copy: list[str]) -> tuple[LockstepRobot, list]:
    """The imitator's planner over the stream's predictions (in order); every chosen request is
    performed by a second robot. Returns the copy robot and (choice, reply) pairs."""
    planner = ImitationPlanner(ranges=PrimitiveRanges())
    copy = LockstepRobot(build_controller(ControllerConfig(primitives=primitives_for_copy)))
    copy.run_until_idle()
    choices = []
    for m in messages:  # stream order; the grace period (wall time) is stood in for by the stream clock
        planner.add(m, now=m.stamp)
        for choice in planner.due(now=m.stamp):
            choices.append(choice)
    for choice in planner.due(now=float("inf")):
        choices.append(choice)
    performed = []
    for choice in choices:
        if choice.request is None:
            performed.append((choice, None))
            continue
        reply = copy.submit(choice.request)
        if reply.accepted:
            copy.run_until_idle()
        performed.append((choice, reply))
    return copy, performed


def imitation_figures(copy, performed, truth, primitives, kin: Robot) -> dict:
    errors, right, unmatched, not_imitated, rejected = [], 0, 0, 0, 0
    for choice, reply in performed:
        if choice.request is None:
            not_imitated += 1
            continue
        if not reply.accepted:
            rejected += 1
            continue
        original = next((t for t in truth if t[0].start - 0.1 <= choice.chosen.start_time <= t[0].end), None)
        if original is None:
            unmatched += 1
            continue
        mv, end = original
        right += choice.request.primitive == mv.label
        finished = copy.event("finished", choice.request.id)
        q = copy.frames[int(round(finished.sim_time * RATE))]
        errors.append(100 * float(np.linalg.norm(kin.site_position(primitives[mv.label].effector, q) - end)))
    return {
        "imitation_end_error_cm_median": round(float(np.median(errors)), 3) if errors else None,
        "imitation": {"copies": len(errors), "of_movements": len(truth), "right_primitive": right,
                      "end_error_cm_p90": round(float(np.percentile(errors, 90)), 3) if errors else None,
                      "not_imitated": not_imitated, "rejected": rejected, "not_a_performed_movement": unmatched},
    }


# ------------------------------------------------------------------------------ 5. human punches
def human_punches(clip_path: Path, kin: Robot, resample_hz: float | None) -> dict:
    from services.replayer.main import ReplayConfig, load_clip
    from shared.mocap.segments import SegmentFile

    clip = load_clip(ReplayConfig(file=str(clip_path), resample_hz=resample_hz))
    human = Primitive.load(HUMAN_PUNCH)
    predictor = build_predictor(PredictorConfig(primitives=[str(HUMAN_PUNCH)]))
    messages, wall, _, _ = predict_stream(clip.times, clip.q, [human], predictor, "mocap", "punch")
    finals = [m for m in messages if m.final]
    copy, performed = imitate(messages, ["jab", "punch"])
    # the human's punches: the segments the primitive was fitted on (onset − 2 frames to full extension)
    segments = SegmentFile.load(PRIMITIVES_DIR / "segments" / "punch.json").segments
    fps = 30.0  # the source clip's rate; the segments are in its frame numbers
    spans = [(s.start / fps, s.end / fps) for s in segments if Path(s.file).name == clip_path.name]
    hand = np.array([kin.site_position("r_fist", q) for q in clip.q])
    shoulder = np.array([kin.body_positions(q)["r_shoulder"] for q in clip.q])
    path_cm, end_cm, rel_end_cm, predicted_50, lag_cm = [], [], [], [], []
    for choice, reply in performed:
        if choice.request is None or reply is None or not reply.accepted:
            continue
        started, finished = copy.event("started", choice.request.id), copy.event("finished", choice.request.id)
        a, b = int(round(started.start_time * RATE)), int(round(finished.sim_time * RATE))
        robot_fist = np.array([kin.site_position("r_fist", q) for q in copy.frames[a:b + 1]])
        robot_shoulder = np.array([kin.body_positions(q)["r_shoulder"] for q in copy.frames[[a, b]]])
        t0, t1 = choice.chosen.start_time, choice.chosen.start_time + choice.chosen.duration_s
        u = np.linspace(0, 1, 21)
        human_path = np.stack([np.interp(t0 + u * (t1 - t0), clip.times, hand[:, d]) for d in range(3)], axis=1)
        robot_path = np.stack([np.interp(u, np.linspace(0, 1, len(robot_fist)), robot_fist[:, d]) for d in range(3)], axis=1)
        path_cm.append(100 * float(np.linalg.norm(robot_path - human_path, axis=1).mean()))
        end_cm.append(100 * float(np.linalg.norm(robot_fist[-1] - human_path[-1])))
        lag_cm.append(100 * float(np.linalg.norm(robot_fist[-1] - np.array(choice.request.target))))
        k_end = int(np.searchsorted(clip.times, t1))
        k_end = min(k_end, len(clip.times) - 1)
        rel_end_cm.append(100 * float(np.linalg.norm((robot_fist[-1] - robot_shoulder[1]) - (hand[k_end] - shoulder[k_end]))))
    for s0, s1 in spans:  # the prediction at half of each true punch against its true end
        m = newest(messages, "punch", s0 - 0.3, s0 + 0.5 * (s1 - s0))
        truth_end = hand[int(np.argmin(np.abs(clip.times - s1)))]
        if m is not None and m.end_position is not None:
            predicted_50.append(100 * float(np.linalg.norm(np.array(m.end_position) - truth_end)))
    return {
        "clip": clip_path.name, "fps": round(clip.fps, 2), "punches_in_clip": len(spans),
        "movements_predicted_to_the_end": len(finals),
        "imitated": sum(1 for c, r in performed if c.request is not None and r is not None and r.accepted),
        "not_imitated": [c.reason for c, r in performed if c.request is None],
        "rejected": [r.reason for c, r in performed if r is not None and not r.accepted],
        "fist_path_distance_cm_mean": round(float(np.mean(path_cm)), 2) if path_cm else None,
        "fist_end_distance_cm_median": round(float(np.median(end_cm)), 2) if end_cm else None,
        "fist_end_relative_to_shoulder_cm_median": round(float(np.median(rel_end_cm)), 2) if rel_end_cm else None,
        "robot_short_of_its_target_cm_median": round(float(np.median(lag_cm)), 2) if lag_cm else None,
        "end_error_cm_at_50_percent_median": round(float(np.median(predicted_50)), 2) if predicted_50 else None,
        "update_us": round(float(np.median(wall)), 1) if wall else None,
        "what": "robot punch (derived) vs the retargeted human's fist, both time-normalized over the movement "
                "(human: fitted start and duration; robot: started..finished); the human punch primitive was "
                "fitted on these very punches, so its predictions here are optimistic",
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--movements", type=int, default=120)
    parser.add_argument("--seed", type=int, default=0, help="of the ares dataset's plan")
    parser.add_argument("--quick", action="store_true", help="6 movements (a smoke test)")
    parser.add_argument("--punch-clip", type=Path, default=None, help=f"default: the mocap folder's {PUNCH_CLIP}")
    parser.add_argument("--punch-resample-hz", type=float, default=None, help="resample the punch clip (default: its 30 fps)")
    args = parser.parse_args()
    count = 6 if args.quick else args.movements
    clip = args.punch_clip or mocap_dir() / PUNCH_CLIP
    load_before = os.getloadavg()
    t_start = time.perf_counter()
    kin = Robot.load()
    primitives = {n: Primitive.load(PRIMITIVES_DIR / f"{n}.json") for n in NAMES}
    times, frames, movements, requests, key = robot_movements(count, args.seed)
    t_gen = time.perf_counter()
    predictor = build_predictor(PredictorConfig(primitives=list(NAMES)))
    messages, wall, cpu, first = predict_stream(times, frames, [primitives[n] for n in NAMES], predictor, "robot", "ares")
    figures, truth = robot_figures(times, frames, movements, requests, messages, primitives, kin)
    copy, performed = imitate(messages, list(NAMES))
    figures.update(imitation_figures(copy, performed, truth, primitives, kin))
    human = human_punches(clip, kin, args.punch_resample_hz) if clip.is_file() else {"skipped": f"{clip} not found"}
    update = float(np.median(wall))
    result = {
        "benchmark": "prediction",
        "quick": bool(args.quick),
        "movements": len(movements),
        "generator": f"the evaluation's ares dataset (seed {args.seed}, over the bus, ares sim --lockstep), key {key[:12]}",
        "recognizer": "paper, n=2",
        **figures,
        "update_us": round(update, 1),
        "update_us_p99": round(float(np.percentile(wall, 99)), 1),
        "update_cpu_us": round(float(np.median(cpu)), 1),
        "track_start_us_median": round(float(np.median(first)), 1) if first else None,
        "updates": len(wall),
        "human_punch": human,
        "load_average_1min": {"before": round(load_before[0], 2), "after": round(os.getloadavg()[0], 2)},
        "wall_s": {"generate": round(t_gen - t_start, 1), "total": round(time.perf_counter() - t_start, 1)},
        "targets": TARGETS,
    }
    e = figures["end_error_cm"]
    result["met"] = {
        "end_error_cm_50": e["50"] is not None and e["50"] <= TARGETS["end_error_cm_50"],
        "end_error_cm_75": e["75"] is not None and e["75"] <= TARGETS["end_error_cm_75"],
        "imitation_end_error_cm_median": figures["imitation_end_error_cm_median"] is not None
        and figures["imitation_end_error_cm_median"] <= TARGETS["imitation_end_error_cm_median"],
        "update_us": update <= TARGETS["update_us"],
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
