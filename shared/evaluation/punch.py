"""Where the human ``punch`` primitive comes from, per held-out actor (leave-one-actor-out hook).

A *punch source* is a function ``source(held_out) -> (primitive, trained_on)``: the punch to use on
the clips of actor ``held_out`` (``None``: on clips of no strike actor, e.g. animations and mocap)
and the actors whose motion went into it. A fold is *held out* when its actor is not in
``trained_on``; the report says so per actor, so a source that cannot leave an actor out (the
committed punch, fitted from Bandai-Namco alone) is never reported as leave-one-actor-out.

Register another source (e.g. one that fits from the ``human_strikes`` segment files of the other
actors with ``shared.mocap.segments.fit_primitive``) by adding it to :data:`PUNCH_SOURCES`;
``ares eval --punch NAME`` picks it.

The punch is a right-hand primitive; a left punch is recognized on the mirrored stream
(``shared.mocap.segments.mirror_q``), and the punch classifier's decision on a frame is "either
hand": the right-hand primitive on the stream or on its mirror image.
"""

from __future__ import annotations

from collections.abc import Callable

from shared.primitive import PRIMITIVES_DIR, Primitive

COMMITTED_PUNCH = PRIMITIVES_DIR / "segments" / "punch.primitive.json"
PunchSource = Callable[[str | None], tuple[Primitive, frozenset[str]]]


def committed_punch(held_out: str | None) -> tuple[Primitive, frozenset[str]]:
    """``models/primitives/segments/punch.primitive.json`` for every fold (fitted on Bandai-Namco)."""
    return Primitive.load(COMMITTED_PUNCH), frozenset({"bandai-namco"})


#: Name → source. Add yours here.
PUNCH_SOURCES: dict[str, PunchSource] = {"committed": committed_punch}


def punch_source(name: str) -> PunchSource:
    try:
        return PUNCH_SOURCES[name]
    except KeyError:
        raise ValueError(f"unknown punch source {name!r}; known: {', '.join(sorted(PUNCH_SOURCES))}") from None
