"""``ares warm``: do ahead of time what the first start of the services would do on a new machine.

Compiles every numba kernel into the shared cache (``shared.NUMBA_CACHE_DIR``) and builds the
recognition tables of each primitive (§V) and the tracking model's templates into ``.cache/recognition``; prints one line per step and a
JSON summary. The Docker image runs it at build time so its containers start in seconds.

Run: ``ares warm`` · ``ares warm jab hook``
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from shared import NUMBA_CACHE_DIR
from shared.config import ConfigError, load_config
from shared.primitive import PRIMITIVES_DIR, primitive_names


@dataclass
class WarmConfig:
    """Compile the numba kernels and build the recognition tables, so services start fast.

    On a new machine the first `ares classify` compiles the recognition kernels (about a minute)
    and builds its primitive's tables (seconds); this does it for every primitive ahead of time
    (the Docker image runs it at build time). Both caches live under .cache/ in the repository;
    numba keys its cache by CPU, so a machine with another CPU model compiles once more.

    examples:
      ares warm
      ares warm jab hook --epsilon-deg 1.0
    """

    primitives: list[str] = field(default_factory=list, metadata={
        "help": "primitives to build tables for (default: every one in models/primitives)", "positional": True,
        "nargs": "*", "metavar": "PRIMITIVE"})
    epsilon_deg: float = field(default=0.75, metadata={"help": "ε of the tables, degrees (as `ares classify --epsilon-deg`)"})

    def __post_init__(self) -> None:
        unknown = sorted(set(self.primitives) - set(primitive_names()))
        if unknown:
            raise ConfigError(f"no primitive {', '.join(map(repr, unknown))} in {PRIMITIVES_DIR} "
                              f"(known: {', '.join(primitive_names())})")


@contextmanager
def _step(what: str, timings: dict[str, float]) -> Iterator[None]:
    """One line when a step starts and one with its time when it ends (stderr)."""
    print(f"ares warm: {what} …", file=sys.stderr, flush=True)
    started = time.monotonic()
    yield
    timings[what] = round(time.monotonic() - started, 2)
    print(f"ares warm: {what}: {timings[what]:.1f} s", file=sys.stderr, flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    cfg = load_config(WarmConfig, argv, prog="ares warm")
    timings: dict[str, float] = {}
    with _step("interpolation and RBF kernels", timings):
        from shared.primitive import Primitive

        first = Primitive.load(PRIMITIVES_DIR / f"{(cfg.primitives or primitive_names())[0]}.json")
        first.trajectory(first.exemplar_adverbs.mean(axis=0), np.linspace(0.0, 1.0, 5))  # runs the lazily typed kernels too
    with _step("recognition kernels", timings):
        from services.classifier.main import ClassifierConfig, build_classifier
    for name in cfg.primitives or primitive_names():
        with _step(f"{name}: recognition tables", timings):
            primitive = Primitive.load(PRIMITIVES_DIR / f"{name}.json")
            clf = build_classifier(primitive, ClassifierConfig(primitive=name, epsilon_deg=cfg.epsilon_deg))
            clf.batch(np.zeros((clf.n, len(clf.dofs))))
    names = cfg.primitives or primitive_names()
    with _step(f"tracking model ({', '.join(names)}): kernels and templates", timings):
        from services.classifier.main import build_vocabulary, load_primitives

        from services.classifier.compiled import warm as warm_compiled

        vocabulary = build_vocabulary(load_primitives(names), ClassifierConfig(primitive=list(names)))  # as `ares classify`
        warm_compiled(vocabulary)  # its compiled one-frame path and message writer
    print(json.dumps({"numba_cache": str(NUMBA_CACHE_DIR), "seconds": timings}))
    return 0
