"""The client side of the controller's perform protocol (``robot/{robot}/perform``): one request,
one reply. Used by ``ares perform``, the demo and the evaluation's dataset generator.

Usage::

    reply = perform(session, "ares", PerformRequest(primitive="jab"), timeout_s=10.0)   # None: no answer
"""

from __future__ import annotations

import time

from shared import keys
from shared.codec import decode_message, encode_message, json_encoding
from shared.messages import PerformReply, PerformRequest

RETRY_S = 0.05


def perform(session, robot: str, request: PerformRequest | bytes, timeout_s: float = 10.0) -> PerformReply | None:
    """Send one request and return the controller's reply (None if nobody answered in time)."""
    payload = request if isinstance(request, bytes) else encode_message(request)
    deadline = time.monotonic() + timeout_s
    while True:
        # A session that has just connected may not know the controller's queryable yet: the get
        # then ends at once with no reply (the request reached nobody), so it is safe to retry.
        for reply in session.get(keys.perform(robot), payload=payload, encoding=json_encoding(PerformRequest),
                                 timeout=max(0.01, deadline - time.monotonic())):
            if reply.ok is not None:
                return decode_message(PerformReply, reply.ok.payload.to_bytes())
        if time.monotonic() + RETRY_S >= deadline:
            return None
        time.sleep(RETRY_S)
