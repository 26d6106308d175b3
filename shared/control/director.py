"""The *director* (§IV-A): a reactive planner that validates perform requests, queues them,
and activates the next one when its primitive's precondition (the guard) holds.

Usage::

    director = Director(modules, max_queue=8)
    reply, pending = director.submit(payload_bytes, sim_time=t)   # reply: accepted + id, or rejected
    nxt = director.next_ready("guard", achieved=True, held_s=0.3)  # Pending or None (rest_s respected)
"""

from __future__ import annotations

import itertools
import json
import uuid
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass

from shared import limits
from shared.codec import CodecError, decode_message
from shared.control.primitive_module import Plan, PrimitiveModule, Rejection
from shared.messages import PerformReply, PerformRequest

REST_TOLERANCE_S = 1e-6  # rests are counted in ticks of a float sim clock


@dataclass
class Pending:
    id: str
    request: PerformRequest
    plan: Plan
    module: PrimitiveModule
    deadline: float | None = None  # monotonic wall time after which it expires unstarted (None: never)


class Director:
    def __init__(self, modules: Mapping[str, PrimitiveModule], max_queue: int = 8) -> None:
        if max_queue < 1:
            raise ValueError("max_queue must be ≥ 1")
        self.modules = dict(modules)
        self.max_queue = max_queue
        self.queue: deque[Pending] = deque()
        self._ids = itertools.count(1)
        self._prefix = uuid.uuid4().hex[:6]

    def _new_id(self) -> str:
        return f"{self._prefix}-{next(self._ids)}"

    def submit(self, payload: bytes | str | None, sim_time: float | None = None,
               active_id: str | None = None, not_ready: str | None = None) -> tuple[PerformReply, Pending | None]:
        """Validate, plan and queue one request; never raises for bad input. ``not_ready``: the
        reason every valid request is refused now (code ``not_ready``)."""
        guess_id, guess_primitive = _peek(payload)
        try:
            if payload is None or len(payload) == 0:
                raise Rejection("malformed", "empty perform request: send a PerformRequest JSON object")
            try:
                request = decode_message(PerformRequest, payload)
            except CodecError as exc:
                raise Rejection("malformed", str(exc)) from None
            guess_id, guess_primitive = request.id or guess_id, request.primitive
            module = self.modules.get(request.primitive)
            if module is None:
                raise Rejection("unknown_primitive", f"unknown primitive {request.primitive!r}; "
                                f"known: {', '.join(sorted(self.modules))}")
            if request.id is not None and (request.id == active_id or any(p.id == request.id for p in self.queue)):
                raise Rejection("malformed", f"id {request.id!r} is already queued or running")
            if not_ready is not None:
                raise Rejection("not_ready", not_ready)
            plan = module.plan(request)
            if len(self.queue) >= self.max_queue:
                raise Rejection("queue_full", f"{len(self.queue)} requests are already queued (max {self.max_queue})")
        except Rejection as rej:
            return PerformReply(accepted=False, id=guess_id or "", primitive=guess_primitive or "", code=rej.code,
                                reason=rej.reason, sim_time=sim_time), None
        pending = Pending(request.id or self._new_id(), request, plan, module)
        self.queue.append(pending)
        reply = PerformReply(accepted=True, id=pending.id, primitive=module.name, duration_s=plan.duration_s,
                             params=[float(x) for x in plan.params], queue_position=len(self.queue) - 1,
                             sim_time=sim_time)
        return reply, pending

    def next_ready(self, posture: str, achieved: bool, held_s: float = float("inf")) -> Pending | None:
        """Pop the oldest request if its primitive's precondition holds and has been held for the
        request's ``rest_s`` (``held_s``: how long it has been achieved); FIFO, no overtaking."""
        if not self.queue:
            return None
        head = self.queue[0]
        if head.module.precondition(posture, achieved) and held_s >= head.request.rest_s - REST_TOLERANCE_S:
            return self.queue.popleft()
        return None

    def expire(self, now: float) -> list[Pending]:
        """Remove and return the queued requests whose deadline has passed."""
        gone = [p for p in self.queue if p.deadline is not None and now > p.deadline]
        for p in gone:
            self.queue.remove(p)
        return gone

    def drain(self) -> list[Pending]:
        out = list(self.queue)
        self.queue.clear()
        return out


def _peek(payload: bytes | str | None) -> tuple[str, str]:
    """Best-effort id and primitive of a request that may not validate (for the rejection reply):
    only from a payload within shared.limits, and only values within them, so nothing oversized or
    deeply nested is parsed here or echoed back."""
    try:
        if not payload:
            return "", ""
        limits.check_json(payload)
        data = json.loads(payload)
    except (ValueError, TypeError, RecursionError):
        return "", ""
    if not isinstance(data, dict):
        return "", ""
    rid, prim = data.get("id"), data.get("primitive")
    return ((rid if isinstance(rid, str) and len(rid) <= limits.MAX_ID_CHARS else ""),
            (prim if isinstance(prim, str) and len(prim) <= limits.MAX_NAME_CHARS else ""))
