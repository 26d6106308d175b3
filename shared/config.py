"""The one config loader: a dataclass per program, filled from defaults < TOML file < env < flags.

Each field's ``metadata={"help": ...}`` becomes its ``--flag`` help; ``"positional": True`` makes it
a positional argument; ``"nargs"`` fixes how many values a list flag takes (e.g. 3 for X Y Z);
``"metavar"`` names the value; ``"parse"`` converts (and checks) each value given as a flag.
Validation lives in ``__post_init__`` and raises :class:`ConfigError`.
Environment variables are ``ARES_<FIELD>`` (lists comma-separated); ``--config FILE.toml`` holds
the same field names (``-`` or ``_``). A list flag given twice keeps both (``--connect A --connect
B`` is ``--connect A B``).

``--help`` shows the config class's docstring (written for the person running the command), the
command's own options, then the service and Zenoh bus options every command shares; every parser
also has ``--version`` and ``--print-config`` (print the settings as resolved from every source, as
JSON, and exit: what a deployment's test checks its commands with).

Usage::

    @dataclass
    class SimConfig(ServiceConfig):
        rate_hz: float = field(default=100.0, metadata={"help": "joint_states publish rate"})

    cfg = load_config(SimConfig, argv, prog="ares sim")
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import json
import os
import shutil
import sys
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


def endpoint(value: str) -> str:
    """A Zenoh endpoint from the command line (``tcp/host:port``); the error says how to fix it."""
    if "/" not in value:
        raise argparse.ArgumentTypeError(
            f"endpoint {value!r} must look like tcp/127.0.0.1:7447 (an option that takes several values takes "
            "every word after it: give positional arguments first, or repeat the flag per value)")
    return value


@dataclass
class BusConfig:
    """Zenoh session settings shared by every program (the flags of zenoh-python's examples)."""

    mode: str = field(default="peer", metadata=_help(
        "Zenoh mode: peer (the default: talks to other peers directly), client (everything through the "
        "router it connects to: for services on other hosts) or router"))
    connect: list[str] = field(default_factory=lambda: [DEFAULT_ENDPOINT], metadata=_help(
        "Zenoh endpoints to connect to, e.g. tcp/10.0.0.5:7447 (repeatable; with no value: none)", metavar="EP",
        parse=endpoint))
    listen: list[str] | None = field(default=None, metadata=_help(
        "endpoints to listen on; default loopback only: a free port on 127.0.0.1 (peer), "
        f"{DEFAULT_ENDPOINT} (router), none (client); --listen with no endpoint: none", metavar="EP", parse=endpoint))
    zenoh_config: str | None = field(default=None, metadata=_help(
        "Zenoh JSON5 config file (the flags above override it)", metavar="FILE.json5"))
    multicast_scouting: bool = field(default=False, metadata=_help("find peers by UDP multicast (off: only the endpoints named)"))
    credentials: str | None = field(default=None, metadata=_help(
        "file holding this program's Zenoh credentials, one line user:password (or set ARES_USER and "
        "ARES_PASSWORD); never pass a password as a flag (docs/security.md)", metavar="FILE"))
    credentials_dir: str | None = field(default=None, metadata=_help(
        "a deployment's credentials (`ares credentials DIR`): join with DIR/<this program's role>.cred "
        "(sim: simulator, classify: classifier, perform: operator, watch: observer, ...) unless --credentials "
        "is given", metavar="DIR"))

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client", "router"):
            raise ConfigError(f"mode must be peer, client or router, got {self.mode!r}")
        for ep in [*self.connect, *(self.listen or [])]:
            if "/" not in ep:
                raise ConfigError(f"endpoint {ep!r} must look like tcp/127.0.0.1:7447")
        from shared.credentials import CredentialsError, program_credentials

        try:  # fail here, with the file named, rather than when the session opens
            program_credentials(self.credentials)
        except CredentialsError as exc:
            raise ConfigError(str(exc)) from None

    def listen_endpoints(self) -> list[str]:
        """Where this program listens: ``--listen`` if given, else :data:`DEFAULT_LISTEN` for its mode."""
        return list(self.listen) if self.listen is not None else list(DEFAULT_LISTEN[self.mode])


@dataclass
class ServiceConfig(BusConfig):
    """Settings every service has besides the bus."""

    robot: str = field(default="ares", metadata=_help("robot id used in keys robot/{robot}/...", metavar="ID"))
    instance: str | None = field(default=None, metadata=_help(
        "instance name for the liveliness token service/{name}/{instance} (default: host-pid)", metavar="NAME"))
    log_level: str = field(default="INFO", metadata=_help("logging level: DEBUG, INFO, WARNING or ERROR", metavar="LEVEL"))
    stats_period_s: float = field(default=1.0, metadata=_help(
        "publish counters on service/{name}/{instance}/stats every this many s (0 = never)", metavar="S"))
    warn_no_peer_s: float = field(default=NO_PEER_WARNING_S, metadata=_help(
        "warn when this long has passed, in s, reaching no Zenoh peer (nothing, or only routers); 0 = never",
        metavar="S"))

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
    given = {k: v for k, v in vars(args).items() if k not in ("config", "print_config")}
    values: dict[str, Any] = {}
    try:
        if args.config:
            values.update(_from_toml(cls, Path(args.config)))
        values.update(_from_env(cls, os.environ if env is None else env))
        values.update(given)
        _credentials_of_role(cls, values, prog)
        cfg = cls(**values)
    except ConfigError as exc:
        parser.error(str(exc))
    except TypeError as exc:  # a required positional missing from every source
        parser.error(str(exc))
    if getattr(args, "print_config", False):
        print(json.dumps(dataclasses.asdict(cfg), indent=1))
        sys.exit(0)
    return cfg


def _credentials_of_role(cls: type, values: dict[str, Any], prog: str | None) -> None:
    """``--credentials-dir DIR``: ``credentials`` becomes DIR/<role>.cred of this program's role
    (shared.credentials.PROGRAM_ROLES), unless a credentials file is named. Programs with a role only:
    ``ares up`` has its own --credentials-dir, for its children."""
    from shared.credentials import PROGRAM_ROLES, role_credentials

    if not issubclass(cls, BusConfig) or prog not in PROGRAM_ROLES:
        return
    if values.get("credentials_dir") and not values.get("credentials"):
        values["credentials"] = str(role_credentials(values["credentials_dir"], prog))


def version() -> str:
    """The installed version of this project (``ares --version``)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("ares-primitives")
    except PackageNotFoundError:
        return "unknown (not installed: run make venv)"


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Keeps the description's paragraphs and lists as written; wraps option help at 100 columns."""

    def __init__(self, prog: str) -> None:
        super().__init__(prog, max_help_position=32, width=min(100, _terminal_width()))


def _terminal_width() -> int:
    return shutil.get_terminal_size((100, 24)).columns


#: Option groups in --help, by the class that declares a field (the command's own options come first).
_GROUPS = (("BusConfig", "Zenoh bus (the same in every command; see docs/bus.md)"), ("ServiceConfig", "service"))


def _description(cls: type) -> str | None:
    """The config class's own docstring; None for the signature dump dataclass() writes when it has none."""
    doc = cls.__dict__.get("__doc__")
    if not doc or doc.startswith(f"{cls.__name__}("):
        return None
    return inspect.cleandoc(doc)


def _usage(cls: type) -> str:
    words = ["%(prog)s"]
    for f in dataclasses.fields(cls):
        if f.init and f.metadata.get("positional"):
            name = f.metadata.get("metavar", f.name.upper())
            nargs = f.metadata.get("nargs")
            words.append(f"[{name} ...]" if nargs == "*" else f"{name} [{name} ...]" if nargs == "+" else name)
    return " ".join([*words, "[options]"])


def build_parser(cls: type, *, prog: str | None = None, description: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, usage=_usage(cls), description=description or _description(cls),
                                     formatter_class=HelpFormatter, argument_default=argparse.SUPPRESS)
    parser.add_argument("--version", action="version", version=f"%(prog)s {version()}")
    parser.add_argument("--config", default=None, metavar="FILE.toml",
                        help="read settings from a TOML file (same names as the flags)")
    parser.add_argument("--print-config", action="store_true", default=False,
                        help="print the settings from every source (defaults, file, ARES_* environment, flags) "
                             "as JSON and exit")
    hints = typing.get_type_hints(cls)
    # a field belongs to the most basic class that declares it (ServiceConfig's fields include BusConfig's)
    owners = {name: title for base, title in reversed(_GROUPS) for name in _field_names(cls, base)}
    groups: dict[str, argparse._ArgumentGroup] = {}
    for f in dataclasses.fields(cls):
        if not f.init or f.metadata.get("cli") is False:
            continue
        title = owners.get(f.name)
        target = parser if title is None else groups.get(title) or groups.setdefault(title, parser.add_argument_group(title))
        _add_field(target, f, hints[f.name])
    # argparse prints groups in creation order: move the shared ones after the command's own options
    parser._action_groups = [g for g in parser._action_groups if g.title not in groups] + list(groups.values())
    return parser


def _field_names(cls: type, base_name: str) -> set[str]:
    """Fields of ``cls`` declared by its base class named ``base_name`` (empty if it has none)."""
    base = next((b for b in cls.__mro__ if b.__name__ == base_name and dataclasses.is_dataclass(b)), None)
    return {f.name for f in dataclasses.fields(base)} if base is not None else set()


def _add_field(parser, f: dataclasses.Field, hint: Any) -> None:
    kind, inner, optional = _kind(hint)
    inner = f.metadata.get("parse", inner)
    flag = "--" + f.name.replace("_", "-")
    helptext = f.metadata.get("help", "")
    default = _default(f)
    if default is not dataclasses.MISSING and default not in (None, [], "", False):
        shown = " ".join(map(str, default)) if isinstance(default, list) else default
        helptext += f" (default: {shown})"
    kwargs: dict[str, Any] = {"help": helptext}
    if f.metadata.get("choices"):
        kwargs["choices"] = f.metadata["choices"]
    metavar = f.metadata.get("metavar")
    if kind is bool:
        parser.add_argument(flag, action=argparse.BooleanOptionalAction, **kwargs)
    elif kind is list:
        nargs = f.metadata.get("nargs", "+" if f.metadata.get("positional") else "*")
        if metavar:
            kwargs["metavar"] = metavar
        if f.metadata.get("positional"):
            parser.add_argument(f.name, type=inner, nargs=nargs, **kwargs)
        else:
            # extend: --connect A --connect B keeps both; an absent flag keeps the default, not extends it
            parser.add_argument(flag, type=inner, nargs=nargs, action="extend", **kwargs)
    elif f.metadata.get("positional"):
        nargs = "?" if default is not dataclasses.MISSING else None
        parser.add_argument(f.name, type=kind, nargs=nargs, metavar=metavar or f.name.upper(), **kwargs)
    else:
        parser.add_argument(flag, type=_or_none(kind) if optional and kind is not str else kind,
                            metavar=metavar or _metavar(f.name, kind), **kwargs)


def _or_none(kind: type):
    """An optional number on the command line: '' or 'none' is None (as in ARES_* variables)."""
    def parse(value: str):
        return None if value.strip().lower() in ("", "none") else kind(value)

    parse.__name__ = kind.__name__  # argparse names the type in its error message
    return parse


def _metavar(name: str, kind: type) -> str:
    """What a value is called in --help when the field does not say: S for seconds, HZ, N, X, NAME."""
    if kind is float:
        return "S" if name.endswith(("_s", "_seconds")) else "HZ" if name.endswith("_hz") else "X"
    if kind is int:
        return "N"
    return name.rsplit("_", 1)[-1].upper()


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
