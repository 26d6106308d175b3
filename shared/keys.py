"""The Zenoh key table: every key expression the system uses, in one place (see README, "Keys").

Segments in braces are single chunks (no '/'); use :func:`chunk` to check user-provided ones.

| key                                          | writer        | payload                          |
|----------------------------------------------|---------------|----------------------------------|
| robot/{robot}/joint_states                   | simulator     | JointState (binary, shared.codec)|
| robot/{robot}/joint_commands                 | controller    | JointCommand (binary)            |
| robot/{robot}/perform                        | controller    | queryable: PerformRequest/Reply  |
| robot/{robot}/events                         | controller    | ControllerEvent (JSON)           |
| mocap/{stream}/joint_states                  | replayer      | JointState (binary)              |
| recognition/{source}/{stream}                | classifier    | RecognitionBatch (JSON): every hosted primitive, a run of frames |
| recognition/{source}/{stream}/{primitive}    | classifier    | RecognitionResult                |
| recognition/{source}/{stream}/{primitive}/events | classifier | DecisionEvent (JSON)            |
| prediction/{source}/{stream}/{primitive}     | predictor     | Prediction (JSON)                |
| service/{name}/{instance}                    | every service | liveliness token                 |
| service/{name}/{instance}/stats              | any service   | ServiceStats (JSON)              |
| bus/check/{id}                               | ares demo     | liveliness token (bus self-check)|
| group/{group}/{instance}                     | replicas (classify --group) | liveliness token: who shares the streams |
| {anything}/errors                            | any service   | ErrorReport (JSON)               |

A joint stream is named by its first two chunks: ``{source}/{stream}`` is ``robot/ares`` for the
simulated robot and ``mocap/<name>`` for a replayed file, so a classifier listening on
``*/*/joint_states`` hears both and publishes under ``recognition/{source}/{stream}/…``.
"""

from __future__ import annotations

import re

from shared import limits

_CHUNK = re.compile(r"^[A-Za-z0-9_.\-]+$")

ALL_JOINT_STATES = "*/*/joint_states"
ALL_RECOGNITION = "recognition/**"
#: Every stream's combined results (RecognitionBatch), and no per-primitive key.
ALL_RECOGNITION_BATCHES = "recognition/*/*"
ALL_ERRORS = "**/errors"
ALL_SERVICES = "service/**"
#: Every primitive's decision events (DecisionEvent), and no per-primitive result key.
ALL_DECISION_EVENTS = "recognition/*/*/*/events"
#: Every key of this system.
SYSTEM_KEYS = ("robot/**", "mocap/**", ALL_RECOGNITION, "prediction/**", "service/**")
#: What the recorder subscribes to by default: every key of this system except the per-primitive
#: results ``recognition/{source}/{stream}/{primitive}``. The classifier publishes those only while a
#: subscriber matches them (``--per-primitive matched``), and the batches carry the same values, so a
#: recorder on ``recognition/**`` would make it publish (and pay for) them all the time
#: (docs/recorder.md, "What is recorded"). ``--keys 'recognition/**'`` records them too.
RECORDER_DEFAULT_KEYS = ("robot/**", "mocap/**", ALL_RECOGNITION_BATCHES, ALL_DECISION_EVENTS, "prediction/**",
                         "service/**")


def chunk(value: str, what: str = "key chunk", max_chars: int = limits.MAX_NAME_CHARS) -> str:
    """Validate one key chunk (robot id, stream, primitive, service name): at most ``max_chars``."""
    if not isinstance(value, str) or not _CHUNK.match(value) or len(value) > max_chars:
        raise ValueError(f"{what} must be 1 to {max_chars} letters, digits, '_', '-' or '.', got {limits.shown(value)}")
    return value


def joint_states(robot: str) -> str:
    return f"robot/{chunk(robot, 'robot id')}/joint_states"


def joint_commands(robot: str) -> str:
    return f"robot/{chunk(robot, 'robot id')}/joint_commands"


def perform(robot: str) -> str:
    return f"robot/{chunk(robot, 'robot id')}/perform"


def events(robot: str) -> str:
    return f"robot/{chunk(robot, 'robot id')}/events"


def mocap_joint_states(stream: str) -> str:
    return f"mocap/{chunk(stream, 'stream name')}/joint_states"


def recognition(source: str, stream: str, primitive: str) -> str:
    return f"recognition/{chunk(source, 'source')}/{chunk(stream, 'stream')}/{chunk(primitive, 'primitive')}"


def recognition_batch(source: str, stream: str) -> str:
    """The combined results of one stream: every primitive a classifier process hosts, per run of frames."""
    return f"recognition/{chunk(source, 'source')}/{chunk(stream, 'stream')}"


def recognition_events(source: str, stream: str, primitive: str) -> str:
    return recognition(source, stream, primitive) + "/events"


def prediction(source: str, stream: str, primitive: str) -> str:
    return f"prediction/{chunk(source, 'source')}/{chunk(stream, 'stream')}/{chunk(primitive, 'primitive')}"


def service_token(name: str, instance: str) -> str:
    return f"service/{chunk(name, 'service name')}/{chunk(instance, 'instance', limits.MAX_ID_CHARS)}"


def service_stats(name: str, instance: str) -> str:
    return service_token(name, instance) + "/stats"


def bus_check(instance: str) -> str:
    """A short-lived liveliness token by which a program checks that two peers meet on the bus."""
    return f"bus/check/{chunk(instance, 'instance', limits.MAX_ID_CHARS)}"


def group_member(group: str, instance: str) -> str:
    """A replica's token in a group that shares the joint streams (shared.shares)."""
    return f"group/{chunk(group, 'group')}/{chunk(instance, 'instance')}"


def group_members(group: str) -> str:
    return f"group/{chunk(group, 'group')}/*"


def errors(prefix: str) -> str:
    """The errors key beside a prefix, e.g. ``robot/ares/errors`` or ``service/classifier/jab/errors``."""
    return f"{prefix.rstrip('/')}/errors"


def stream_of(joint_states_key: str) -> tuple[str, str]:
    """``robot/ares/joint_states`` -> ``("robot", "ares")``; raises ValueError for other keys."""
    parts = str(joint_states_key).split("/")
    if len(parts) != 3 or parts[2] != "joint_states":
        raise ValueError(f"not a joint_states key: {joint_states_key!r}")
    return parts[0], parts[1]
