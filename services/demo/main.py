"""``ares demo``: the end-to-end demo (grows with the system; see README).

Today: build a primitive from synthetic exemplars (RBF fit, eqs. 1–6), interpolate a new variation
(Verbs and Adverbs), and stream it as JointState frames through a real Zenoh router to a
subscriber, then print a JSON summary.

Run: ``ares demo [--endpoint tcp/127.0.0.1:17447]``
"""

from __future__ import annotations

import argparse
import json
import threading
import time
from collections.abc import Sequence

import numpy as np

from shared import ares, rbf
from shared.bus import client_config, open_router, open_session
from shared.codec import JointState, decode_joint_state, encode_joint_state
from shared.primitive import Adverb, Exemplar, Primitive


def synthetic_primitive(k: int = 25) -> Primitive:
    """A two-adverb, 4-exemplar 'reach' over three shoulder/elbow DOFs, bell-shaped in time."""
    t = np.linspace(0.0, 1.0, 200)
    s = 10 * t**3 - 15 * t**4 + 6 * t**5  # minimum-jerk profile
    dofs = ["r_shoulder_y", "r_shoulder_z", "r_elbow_y"]
    exemplars = []
    for a in (0.0, 1.0):
        for b in (0.0, 1.0):
            angles = np.stack([(-1.2 - 0.3 * a) * s, (0.4 * b - 0.2) * s, -1.5 + (1.3 + 0.2 * a) * s], axis=1)
            exemplars.append(Exemplar(adverbs=[a, b], duration_s=0.5 + 0.1 * a,
                                      coefficients=rbf.fit_coefficients(t, angles, k).tolist(), source="synthetic"))
    return Primitive(name="reach", dofs=dofs, rbf_count=k,
                     adverbs=[Adverb(name="height", min=0, max=1, unit=""), Adverb(name="side", min=0, max=1, unit="")],
                     exemplars=exemplars)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="ares demo", description=__doc__.split("\n")[0])
    parser.add_argument("--endpoint", default="tcp/127.0.0.1:17447", help="where the demo's router listens")
    args = parser.parse_args(argv)

    primitive = synthetic_primitive()
    coeffs, duration = primitive.variation([0.3, 0.7])
    times = np.arange(0.0, duration, 0.01)
    angles = rbf.evaluate(coeffs, times / duration)

    router = open_router(args.endpoint)
    pub_session = open_session(client_config(args.endpoint))
    sub_session = open_session(client_config(args.endpoint))
    received: list[JointState] = []
    done = threading.Event()

    def on_sample(sample) -> None:
        received.append(decode_joint_state(sample.payload.to_bytes()))
        if len(received) == len(times):
            done.set()

    key = "robot/demo/joint_states"
    sub = sub_session.declare_subscriber(key, on_sample)
    pub = pub_session.declare_publisher(key)
    time.sleep(0.5)  # let the subscription propagate through the router
    full = np.zeros(ares.DOF_COUNT)
    index = [ares.DOF_NAMES.index(d) for d in primitive.dofs]
    for i, (t, q) in enumerate(zip(times, angles)):
        full[index] = q
        pub.put(encode_joint_state(JointState(ares.DOF_NAMES, full, stamp=float(t), seq=i, stream="demo")))
    done.wait(5.0)
    sub.undeclare()
    for s in (pub_session, sub_session, router):
        s.close()
    worst = max((float(np.abs(r.positions[index] - angles[r.seq]).max()) for r in received), default=float("nan"))
    summary = {"primitive": primitive.name, "adverbs": [0.3, 0.7], "duration_s": round(duration, 4),
               "frames_sent": len(times), "frames_received": len(received), "max_abs_error_rad": worst}
    print(json.dumps(summary))
    return 0 if len(received) == len(times) else 1
