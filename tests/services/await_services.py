"""Wait, from inside a test host (a network namespace), until the given services' liveliness
tokens are on the bus; prints the tokens seen as one JSON object, exits 0 when all are there.

    python -m tests.services.await_services --mode client --connect tcp/10.0.0.1:7447 \\
        --timeout-s 60 --tokens 'service/classifier/jab' 'service/recorder/*'
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, field

import zenoh

from shared.bus import open_session
from shared.config import BusConfig, load_config


@dataclass
class AwaitConfig(BusConfig):
    """Wait for liveliness tokens."""

    tokens: list[str] = field(default_factory=list, metadata={"help": "key expressions, each must match a token"})
    timeout_s: float = field(default=30.0, metadata={"help": "give up after this long"})


def main(argv: list[str]) -> int:
    cfg = load_config(AwaitConfig, argv, prog="await_services")
    session = open_session(cfg)
    seen: dict[str, list[str]] = {}
    try:
        deadline = time.monotonic() + cfg.timeout_s
        while time.monotonic() < deadline:
            for expr in cfg.tokens:
                replies = session.liveliness().get(expr, timeout=1.0)
                seen[expr] = sorted(str(r.ok.key_expr) for r in replies if r.ok is not None)
            if all(seen.get(expr) for expr in cfg.tokens):
                break
            time.sleep(0.2)
    except zenoh.ZError as exc:
        print(json.dumps({"error": str(exc), "seen": seen}))
        return 1
    finally:
        session.close()
    print(json.dumps({"seen": seen}), flush=True)
    return 0 if all(seen.get(expr) for expr in cfg.tokens) else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
