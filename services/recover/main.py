"""``ares recover FILE.mcap``: rewrite an MCAP whose writer was killed into a complete, indexed
file holding every complete chunk's messages; prints what was kept (last line: JSON).

Run: ``ares recover recordings/run.mcap`` -> ``recordings/run.recovered.mcap``
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from shared.config import ConfigError, load_config
from shared.recording.recover import RecoverError, recover


@dataclass
class RecoverConfig:
    """Rewrite an MCAP file whose writer was killed into a complete, indexed one.

    Keeps every complete chunk (checked by its CRC) with all schemas, channels and metadata, and
    prints what it kept per topic; the last line is a JSON report.

    examples:
      ares recover recordings/run.mcap               # -> recordings/run.recovered.mcap
    """

    input: str = field(metadata={"help": "the MCAP file to recover", "positional": True})
    output: str | None = field(default=None, metadata={"help": "where to write (default: INPUT with .recovered.mcap)"})

    def __post_init__(self) -> None:
        if not Path(self.input).is_file():
            raise ConfigError(f"{self.input}: no such file")


def main(argv: Sequence[str] | None = None) -> int:
    cfg = load_config(RecoverConfig, argv, prog="ares recover")
    src = Path(cfg.input)
    out = Path(cfg.output) if cfg.output else src.with_name(src.stem + ".recovered.mcap")
    try:
        report = recover(src, out)
    except (RecoverError, OSError) as exc:
        print(f"ares recover: {exc}", file=sys.stderr)
        return 2
    state = "was complete" if report.complete else (f"was cut off ({report.stop_reason}, "
                                                   f"{report.dropped_bytes} bytes dropped)")
    print(f"{src} {state}: recovered {report.messages} messages from {report.chunks} chunks into {out}")
    for topic, n in sorted(report.per_topic.items()):
        print(f"  {n:>9}  {topic}")
    print(json.dumps(report.as_dict()))
    return 0
