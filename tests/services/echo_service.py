"""A tiny real service for testing shared.service: echoes UTF-8 text, reports anything else."""

from __future__ import annotations

import sys

from shared.config import ServiceConfig, load_config
from shared.service import Service


class EchoService(Service):
    name = "echo"

    def start(self) -> None:
        self._out = self.session.declare_publisher("test/echo/out")
        self._sub = self.session.declare_subscriber("test/echo/in", self._on_sample)

    def _on_sample(self, sample) -> None:
        try:
            text = sample.payload.to_bytes().decode("utf-8")
        except UnicodeDecodeError as exc:
            self.report_error("decode", f"payload is not UTF-8: {exc.reason}", str(sample.key_expr))
            return
        self.counters["echoed"] += 1
        self._out.put(text.upper().encode())


if __name__ == "__main__":
    sys.exit(EchoService(load_config(ServiceConfig, sys.argv[1:], prog="echo")).run())
