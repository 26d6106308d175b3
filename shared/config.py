"""The one config loader: a dataclass per program, filled from defaults < TOML file < env < flags.

Each field's ``metadata={"help": ...}`` becomes its ``--flag`` help; ``"positional": True`` makes it
a positional argument; validation lives in ``__post_init__`` and raises :class:`ConfigError`.
Environment variables are ``ARES_<FIELD>`` (lists comma-separated); ``--config FILE.toml`` holds
the same field names (``-`` or ``_``).

Usage::

    @dataclass
    class SimConfig(ServiceConfig):
        rate_hz: float = field(default=100.0, metadata={"help": "joint_states publish rate"})

    cfg = load_config(SimConfig, argv, prog="ares sim")
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import tomllib
import types
import typing
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
#: Where a program listens when --listen is not given: loopback only, by mode (docs/bus.md says why).
DEFAULT_LISTEN = {"peer": ["tcp/127.0.0.1:0"], "router": [DEFAULT_ENDPOINT], "client": []}
#: How long a program may reach no Zenoh peer or router before it warns (s).
NO_PEER_WARNING_S = 5.0
ENV_PREFIX = "ARES_"
C = TypeVar("C")


class ConfigError(ValueError):
    """A configuration value that is missing, malformed or out of range."""


def _help(text: str, **extra: Any) -> dict[str, Any]:
    return {"help": text, **extra}


@dataclass
class BusConfig:
    """Zenoh session settings shared by every program (the flags of zenoh-python's examples)."""

    mode: str = field(default="peer", metadata=_help("Zenoh mode: peer, client or router"))
    connect: list[str] = field(default_factory=lambda: [DEFAULT_ENDPOINT],
                               metadata=_help("endpoints to connect to, e.g. tcp/127.0.0.1:7447"))
    listen: list[str] | None = field(default=None, metadata=_help(
        "endpoints to listen on; default loopback only: a free port on 127.0.0.1 (peer), "
        f"{DEFAULT_ENDPOINT} (router), none (client); --listen with no endpoint: none"))
    zenoh_config: str | None = field(default=None, metadata=_help("Zenoh JSON5 config file (overridden by the flags above)"))
    multicast_scouting: bool = field(default=False, metadata=_help("enable multicast scouting (off: explicit endpoints only)"))

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client", "router"):
            raise ConfigError(f"mode must be peer, client or router, got {self.mode!r}")
        for ep in [*self.connect, *(self.listen or [])]:
            if "/" not in ep:
                raise ConfigError(f"endpoint {ep!r} must look like tcp/127.0.0.1:7447")

    def listen_endpoints(self) -> list[str]:
        """Where this program listens: ``--listen`` if given, else :data:`DEFAULT_LISTEN` for its mode."""
        return list(self.listen) if self.listen is not None else list(DEFAULT_LISTEN[self.mode])


@dataclass
class ServiceConfig(BusConfig):
    """Settings every service has besides the bus."""

    robot: str = field(default="ares", metadata=_help("robot id used in keys robot/{robot}/..."))
    instance: str | None = field(default=None, metadata=_help("instance name for the liveliness token (default host-pid)"))
    log_level: str = field(default="INFO", metadata=_help("logging level: DEBUG, INFO, WARNING, ERROR"))
    stats_period_s: float = field(default=1.0, metadata=_help("how often to publish stats (0 = never)"))
    warn_no_peer_s: float = field(default=NO_PEER_WARNING_S, metadata=_help(
        "warn when this long has passed, in s, reaching no Zenoh peer (nothing, or only routers); 0 = never"))

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.log_level.upper() not in ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL"):
            raise ConfigError(f"log_level must be DEBUG, INFO, WARNING or ERROR, got {self.log_level!r}")
        if self.stats_period_s < 0:
            raise ConfigError("stats_period_s must be ≥ 0")
        if not self.warn_no_peer_s >= 0:
            raise ConfigError("warn_no_peer_s must be ≥ 0")


def load_config(cls: type[C], argv: Sequence[str] | None = None, *, prog: str | None = None,
                description: str | None = None, env: dict[str, str] | None = None) -> C:
    """Build ``cls`` from defaults, ``--config FILE``, ``ARES_*`` env vars and flags, in that order."""
    parser = build_parser(cls, prog=prog, description=description)
    args = parser.parse_args(list(argv) if argv is not None else None)
    given = {k: v for k, v in vars(args).items() if k != "config"}
    values: dict[str, Any] = {}
    try:
        if args.config:
            values.update(_from_toml(cls, Path(args.config)))
        values.update(_from_env(cls, os.environ if env is None else env))
        values.update(given)
        return cls(**values)
    except ConfigError as exc:
        parser.error(str(exc))
    except TypeError as exc:  # a required positional missing from every source
        parser.error(str(exc))
    raise AssertionError("unreachable")


def build_parser(cls: type, *, prog: str | None = None, description: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description=description or (cls.__doc__ or "").strip().split("\n")[0],
                                     argument_default=argparse.SUPPRESS)
    parser.add_argument("--config", default=None, metavar="FILE.toml", help="read settings from a TOML file")
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if not f.init or f.metadata.get("cli") is False:
            continue
        kind, inner, optional = _kind(hints[f.name])
        flag = "--" + f.name.replace("_", "-")
        helptext = f.metadata.get("help", "")
        default = _default(f)
        if default is not dataclasses.MISSING and default not in (None, [], ""):
            helptext += f" (default: {default})"
        kwargs: dict[str, Any] = {"help": helptext}
        if f.metadata.get("choices"):
            kwargs["choices"] = f.metadata["choices"]
        if kind is bool:
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, **kwargs)
        elif kind is list:
            kwargs.update(type=inner, nargs="*" if not f.metadata.get("positional") else "+")
            parser.add_argument(f.name if f.metadata.get("positional") else flag, **kwargs)
        elif f.metadata.get("positional"):
            nargs = "?" if default is not dataclasses.MISSING else None
            parser.add_argument(f.name, type=kind, nargs=nargs, **kwargs)
        else:
            parser.add_argument(flag, type=kind, metavar=f.metadata.get("metavar", f.name.upper()), **kwargs)
    return parser


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
        return f.default_factory()  # type: ignore[misc]
    return dataclasses.MISSING


def _kind(tp: Any) -> tuple[type, type, bool]:
    """(base type, list item type, optional) of a field annotation."""
    optional = False
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        optional = len(args) < len(typing.get_args(tp))
        tp = args[0]
        origin = typing.get_origin(tp)
    if origin in (list, tuple, Sequence):
        return list, typing.get_args(tp)[0], optional
    if tp in (str, int, float, bool):
        return tp, tp, optional
    raise TypeError(f"unsupported config field type {tp!r}")


def _coerce(cls: type, name: str, raw: Any, origin: str) -> Any:
    hints = typing.get_type_hints(cls)
    kind, inner, optional = _kind(hints[name])
    try:
        if isinstance(raw, str):
            if kind is bool:
                low = raw.strip().lower()
                if low not in ("1", "0", "true", "false", "yes", "no", "on", "off"):
                    raise ValueError(f"not a boolean: {raw!r}")
                return low in ("1", "true", "yes", "on")
            if kind is list:
                return [inner(x.strip()) for x in raw.split(",") if x.strip()]
            if optional and raw.strip().lower() in ("", "none"):
                return None
            return kind(raw)
        if kind is list:
            return [inner(x) for x in raw]
        if kind is float and isinstance(raw, int):
            return float(raw)
        if not isinstance(raw, kind):
            raise ValueError(f"expected {kind.__name__}, got {type(raw).__name__}")
        return raw
    except ValueError as exc:
        raise ConfigError(f"{origin}: {name}: {exc}") from None


def _from_env(cls: type, env: dict[str, str] | os._Environ) -> dict[str, Any]:
    out = {}
    for f in dataclasses.fields(cls):
        key = ENV_PREFIX + f.name.upper()
        if key in env:
            out[f.name] = _coerce(cls, f.name, env[key], f"environment {key}")
    return out


def _from_toml(cls: type, path: Path) -> dict[str, Any]:
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read config: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from None
    names = {f.name for f in dataclasses.fields(cls)}
    out = {}
    for key, raw in data.items():
        name = key.replace("-", "_")
        if name not in names:
            raise ConfigError(f"{path}: unknown setting {key!r} (known: {', '.join(sorted(names))})")
        out[name] = _coerce(cls, name, raw, str(path))
    return out
