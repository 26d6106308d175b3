"""Reading JSON files into pydantic models with errors that name the file and the bad field.

The one place for it: primitive files, postures, skeleton maps and segment files all load here.

Usage::

    primitive = load_json_model(Primitive, "models/primitives/jab.json", PrimitiveFileError)
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from collections.abc import Callable
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

M = TypeVar("M", bound=BaseModel)


def format_validation_error(exc: ValidationError) -> str:
    """One clause per problem, each naming the field path, e.g. ``exemplars.3.duration_s: ...``."""
    parts = []
    for err in exc.errors():
        loc = ".".join(str(x) for x in err["loc"])
        msg = err["msg"].removeprefix("Value error, ")
        parts.append(f"{loc}: {msg}" if loc else msg)
    return "; ".join(parts)


def parse_json_model(cls: type[M], text: str | bytes, origin: str, error: type[Exception],
                     extra: dict[str, Any] | None = None) -> M:
    """Parse JSON text and validate it as ``cls``; raise ``error("<origin>: <what is wrong>")``.

    ``extra`` keys are merged into a top-level object before validation (e.g. where it came from).
    """
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise error(f"{origin}: not valid JSON: line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    except UnicodeDecodeError as exc:  # bytes that are not UTF-8 (or -16/-32) text
        raise error(f"{origin}: not UTF-8 text: {exc.reason} at byte {exc.start}") from None
    except RecursionError:
        raise error(f"{origin}: JSON nested too deeply") from None
    if extra and isinstance(data, dict):
        data = {**data, **extra}
    try:
        return cls.model_validate(data)
    except ValidationError as exc:
        raise error(f"{origin}: {format_validation_error(exc)}") from None


def load_json_model(cls: type[M], path: str | Path, error: type[Exception],
                    extra: dict[str, Any] | None = None) -> M:
    """Read a JSON file and validate it as ``cls``; every failure is ``error`` naming the file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise error(f"{path}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not UTF-8 text: {exc.reason} at byte {exc.start}") from None
    return parse_json_model(cls, text, str(path), error, extra)


def write_or_check(files: dict[str, str], directory: Path, script: str, check: bool,
                   differences: Callable[[str, str, Path], list[str]] | None = None) -> int:
    """A generating script's last step: write ``files`` (name → text) into ``directory``, or with
    ``check`` only compare them with what is committed there — by ``differences(name, text,
    committed_path)`` (the reasons they differ; default: any change of the text). Returns the exit
    code (1: stale, the reasons printed)."""
    directory = Path(directory)
    if check:
        stale = {}
        for name, text in files.items():
            path = directory / name
            if not path.exists():
                stale[name] = [f"{path} does not exist"]
            elif differences is not None:
                stale[name] = differences(name, text, path)
            elif path.read_text() != text:
                stale[name] = [f"{path}: the text differs"]
        stale = {name: found for name, found in stale.items() if found}
        for name, found in stale.items():
            print(f"{directory / name} differs from what {script} makes:", file=sys.stderr)
            for line in found[:10]:
                print(f"  {line}", file=sys.stderr)
        if stale:
            print(f"stale: {', '.join(stale)}: run {script}", file=sys.stderr)
            return 1
        print(f"{', '.join(files)}: up to date")
        return 0
    for name, text in files.items():
        (directory / name).write_text(text)
        print(f"wrote {directory / name}")
    return 0
