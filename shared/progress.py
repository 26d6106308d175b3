"""Saying what a slow step is doing, only when it is slow (a numba compile, a table build).

Usage::

    with slow_step("compiling the recognition kernels (first run on this machine)"):
        from shared.recognition import Classifier

prints nothing if the block takes less than ``after_s``; otherwise one line when it has taken that
long and one with the total when it ends, on stderr (logging may not be set up yet: these run
before a service's ``run()``).
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TextIO


@contextmanager
def slow_step(what: str, *, after_s: float = 2.0, stream: TextIO | None = None, prefix: str = "ares") -> Iterator[None]:
    out = stream if stream is not None else sys.stderr
    started = time.monotonic()
    said = threading.Event()

    def say() -> None:
        said.set()
        print(f"{prefix}: {what} …", file=out, flush=True)

    timer = threading.Timer(after_s, say)
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()
        if said.is_set():
            print(f"{prefix}: {what}: done in {time.monotonic() - started:.0f} s", file=out, flush=True)
