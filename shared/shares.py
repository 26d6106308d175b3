"""Replicas of a service that share the joint streams between them, e.g. three containers of
``ares classify jab --group jab`` (``docker compose up --scale classifier-jab=3``).

Each replica declares a liveliness token ``group/{group}/{instance}`` and follows the others'. A
stream belongs to the member with the highest hash of (member, stream key) — rendezvous hashing —
so while the membership is stable every stream has exactly one owner, and when a replica joins
or leaves only the streams it takes or gives up move (about 1/n of them). Every replica still
receives every frame (Zenoh has no load-balanced subscription); it skips the streams it does not
own, which costs a dictionary lookup a batch.

While the replicas' views of the membership differ (the liveliness news takes milliseconds to
cross the bus) a stream can be classified by two of them, or by none, for those frames.

Usage::

    shares = StreamShares(session, "jab", instance)
    if shares.owns("robot/ares/joint_states"): ...
    shares.close()
"""

from __future__ import annotations

import hashlib
import threading

import zenoh

from shared import keys


def rank(member: str, stream_key: str) -> int:
    """The member's weight for a stream: the highest weight owns it."""
    return int.from_bytes(hashlib.blake2b(f"{member}\n{stream_key}".encode(), digest_size=8).digest(), "little")


def owner(members: set[str] | frozenset[str], stream_key: str) -> str:
    return max(sorted(members), key=lambda m: rank(m, stream_key))


class StreamShares:
    """This replica's share of the streams, kept up to date from the group's liveliness tokens."""

    def __init__(self, session: zenoh.Session, group: str, instance: str) -> None:
        self.group, self.instance = keys.chunk(group, "group"), keys.chunk(instance, "instance")
        self._lock = threading.Lock()
        self._members: set[str] = {instance}
        self._owned: dict[str, bool] = {}
        self.changes = 0  # membership changes seen (a gauge for stats)
        self._token = session.liveliness().declare_token(keys.group_member(group, instance))
        self._sub = session.liveliness().declare_subscriber(keys.group_members(group), self._on_token, history=True)

    def _on_token(self, sample: zenoh.Sample) -> None:
        member = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._lock:
            before = set(self._members)
            if sample.kind == zenoh.SampleKind.PUT:
                self._members.add(member)
            elif member != self.instance:
                self._members.discard(member)
            if self._members != before:
                self._owned.clear()
                self.changes += 1

    @property
    def members(self) -> frozenset[str]:
        with self._lock:
            return frozenset(self._members)

    def owns(self, stream_key: str) -> bool:
        with self._lock:
            mine = self._owned.get(stream_key)
            if mine is None:
                if len(self._owned) > 4096:  # keys seen are untrusted input: bound the cache
                    self._owned.clear()
                mine = self._owned[stream_key] = owner(self._members, stream_key) == self.instance
            return mine

    def close(self) -> None:
        self._sub.undeclare()
        self._token.undeclare()
