"""Where the human ``punch`` primitive comes from, per held-out actor (leave-one-actor-out hook).

A *punch source* is a function ``source(held_out) -> (primitive, trained_on)``: the punch to use on
the clips of actor ``held_out`` (``None``: on clips of no strike actor, e.g. animations and mocap)
and the actors whose motion went into it. A fold is *held out* when its actor is not in
``trained_on``; the report says so per actor, so a source that cannot leave an actor out (the
committed punch, fitted from Bandai-Namco alone) is never reported as leave-one-actor-out.

Sources: ``committed`` (the committed Bandai-Namco punch for every fold) and ``actors`` (fitted with
``shared.mocap.segments.fit_primitive`` from the ``human_strikes`` segment files of every actor but
the held-out one — left punches mirrored into right ones — so each fold really is held out; cached
in ``.cache/eval/punch/`` by the segment files' and the fitting code's content). Register another by
adding it to :data:`PUNCH_SOURCES`; ``ares eval --punch NAME`` picks it.

The punch is a right-hand primitive; a left punch is recognized on the mirrored stream
(``shared.mocap.segments.mirror_q``), and the punch classifier's decision on a frame is "either
hand": the right-hand primitive on the stream or on its mirror image.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from functools import lru_cache

import numpy as np

from shared.primitive import PRIMITIVES_DIR, Primitive

COMMITTED_PUNCH = PRIMITIVES_DIR / "segments" / "punch.primitive.json"
STRIKE_SEGMENTS = PRIMITIVES_DIR / "segments" / "human_strikes"
#: The code whose change changes a fitted punch (the cache key).
FIT_SOURCES = ["shared/mocap", "shared/rbf.py", "shared/primitive.py", "shared/interpolation.py",
               "shared/evaluation/punch.py"]
PunchSource = Callable[[str | None], tuple[Primitive, frozenset[str]]]


def committed_punch(held_out: str | None) -> tuple[Primitive, frozenset[str]]:
    """``models/primitives/segments/punch.primitive.json`` for every fold (fitted on Bandai-Namco)."""
    return Primitive.load(COMMITTED_PUNCH), frozenset({"bandai-namco"})


def actors_punch(held_out: str | None) -> tuple[Primitive, frozenset[str]]:
    """A punch fitted from the strike segments of every actor but ``held_out`` (None: all of them)."""
    from shared.mocap.segments import SegmentFile

    files = [SegmentFile.load(p) for p in sorted(STRIKE_SEGMENTS.glob("*.json"))]
    actors = frozenset(f.actor for f in files) - {held_out}
    return _fitted(tuple(sorted(actors))), actors


@lru_cache(maxsize=16)
def _fitted(actors: tuple[str, ...]) -> Primitive:
    from shared.evaluation.cache import DEFAULT_CACHE_DIR, content_key, file_digest, read_entry, source_digest, \
        write_entry
    from shared.decisions import UnstableDecisionError
    from shared.mocap import mocap_dir
    from shared.mocap.segments import SegmentFile, fit_primitive

    paths = sorted(STRIKE_SEGMENTS.glob("*.json"))
    files = [SegmentFile.load(p) for p in paths]
    key = content_key("punch", list(actors), [file_digest(p) for p in paths], source_digest(FIT_SOURCES))
    cached = read_entry(DEFAULT_CACHE_DIR, "punch", key)
    if cached is not None:
        return Primitive.from_json(str(cached["primitive"]), origin=f"punch cache {key[:12]}")
    chosen = [f for f in files if f.actor in actors]
    if not chosen:
        raise ValueError(f"no strike segments of the actors {list(actors)} in {STRIKE_SEGMENTS}")
    segments = [s for f in chosen for s in f.segments]
    dropped: list[str] = []
    while True:
        spec = chosen[0].model_copy(update={
            "segments": segments, "actor": "",
            "description": f"punch fitted from the strikes of {', '.join(actors)}"
                           + (f"; left out (a number at a rounding boundary): {'; '.join(dropped)}" if dropped else "")})
        try:
            primitive = fit_primitive(spec, mocap_dir())
            break
        except UnstableDecisionError as exc:
            # the fit rounds each duration to 6 decimals and refuses one that sits on a boundary
            # (e.g. 5 frames at 30 fps): leave that segment out rather than round it at random
            match = re.match(r"segments\.(\d+)", str(exc))
            if match is None or len(segments) <= 3:
                raise
            dropped.append(str(exc).split(":", 1)[0])
            del segments[int(match.group(1))]
    write_entry(DEFAULT_CACHE_DIR, "punch", key, primitive=np.array(primitive.to_json()))
    return primitive


#: Name → source. Add yours here.
PUNCH_SOURCES: dict[str, PunchSource] = {"committed": committed_punch, "actors": actors_punch}


def punch_source(name: str) -> PunchSource:
    try:
        return PUNCH_SOURCES[name]
    except KeyError:
        raise ValueError(f"unknown punch source {name!r}; known: {', '.join(sorted(PUNCH_SOURCES))}") from None
