"""Zenoh credentials of the programs of a deployment (docs/security.md): who they are, where their
password comes from, and making a fresh set.

A deployment's router (``deploy/zenoh-router.json5``) authenticates every client by user name and
password (Zenoh's ``usrpwd``) against a dictionary file, and its access-control list lets each
user do only its job. One user per *role*: every program of a role shares it (the five classifiers
are all ``classifier``). A program reads its own credentials

* from a file named by ``--credentials FILE`` (or ``ARES_CREDENTIALS=FILE``, or ``credentials`` in a
  ``--config`` TOML file): one line ``user:password``, like a line of the router's dictionary; or
* from the environment: ``ARES_USER`` and ``ARES_PASSWORD``.

Never from a flag: a command line shows in ``ps`` to every user of the host. The password is
read when the session opens and kept in no config object (configs are logged and recorded).

Usage::

    user, password = program_credentials(bus.credentials)      # (None, None): no authentication
    make_credentials(Path("deploy/secrets"))                    # users.txt + <role>.cred, mode 600
"""

from __future__ import annotations

import os
import re
import secrets
import stat
from collections.abc import Iterable, Mapping
from pathlib import Path

#: The roles of deploy/zenoh-router.json5's access-control list, and what each may do besides
#: reading (every authenticated user may subscribe to every key and see liveliness). Every role may
#: also declare its liveliness token and publish stats and errors under service/<role>/**.
ROLES: dict[str, str] = {
    "simulator": "publish robot/*/joint_states and robot/*/errors",
    "controller": "publish robot/*/joint_commands and robot/*/events; serve robot/*/perform",
    "classifier": "publish recognition/**",
    "recorder": "read only (plus its own service/recorder/** stats and errors)",
    "replayer": "publish mocap/*/joint_states",
    "predictor": "publish prediction/** (issue 15's prediction service)",
    "imitator": "query robot/*/perform (issue 15's imitation service)",
    "operator": "query robot/*/perform (ares perform, ares up's checks)",
    "observer": "read only (ares watch, dashboards)",
}
#: The role each program joins as with ``--credentials-dir DIR`` (``DIR/<role>.cred``), by its command.
PROGRAM_ROLES: dict[str, str] = {
    "ares sim": "simulator", "ares controller": "controller", "ares classify": "classifier",
    "ares record": "recorder", "ares replay": "replayer", "ares predict": "predictor", "ares imitate": "imitator",
    "ares perform": "operator", "ares watch": "observer", "ares status": "observer",
}
DICTIONARY = "users.txt"  # the router's dictionary file: one user:password per line
ENV_USER, ENV_PASSWORD = "ARES_USER", "ARES_PASSWORD"
_USER = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")


class CredentialsError(ValueError):
    """Credentials that are missing, malformed or unreadable (the message names the file)."""


def parse_line(line: str, origin: str) -> tuple[str, str]:
    """``user:password`` -> (user, password); the password may contain ':' but no line break."""
    user, sep, password = line.strip("\r\n").partition(":")
    if not sep or not _USER.match(user) or not password or "\n" in password or "\r" in password:
        raise CredentialsError(f"{origin}: expected one line 'user:password' (user: letters, digits, '_', '-', '.'; "
                               "password not empty)")
    return user, password


def read_credentials(path: str | Path) -> tuple[str, str]:
    """The (user, password) in a credentials file: one non-empty line ``user:password``."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise CredentialsError(f"{path}: cannot read credentials: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise CredentialsError(f"{path}: credentials must be UTF-8 text") from None
    lines = [line for line in text.splitlines() if line.strip()]
    if len(lines) != 1:
        raise CredentialsError(f"{path}: expected exactly one line 'user:password', found {len(lines)}")
    return parse_line(lines[0], str(path))


def others_can_read(path: str | Path) -> bool:
    """Whether users other than the owner may read the file (mode & 0o044)."""
    return bool(Path(path).stat().st_mode & (stat.S_IRGRP | stat.S_IROTH))


def program_credentials(path: str | None, env: Mapping[str, str] | None = None) -> tuple[str | None, str | None]:
    """This program's (user, password): from ``path`` if given, else ``ARES_USER`` / ``ARES_PASSWORD``
    from the environment, else (None, None): no authentication."""
    if path:
        return read_credentials(path)
    env = os.environ if env is None else env
    user, password = env.get(ENV_USER), env.get(ENV_PASSWORD)
    if user is None and password is None:
        return None, None
    if not user or not password:
        raise CredentialsError(f"set both {ENV_USER} and {ENV_PASSWORD} (or neither), or give --credentials FILE")
    return parse_line(f"{user}:{password}", f"environment {ENV_USER}/{ENV_PASSWORD}")


def read_dictionary(path: str | Path) -> dict[str, str]:
    """The router's dictionary file: ``{user: password}``, one ``user:password`` a line."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise CredentialsError(f"{path}: cannot read the user dictionary: {exc.strerror or exc}") from None
    users: dict[str, str] = {}
    for number, line in enumerate(lines, 1):
        if line.strip():
            user, password = parse_line(line, f"{path}:{number}")
            if user in users:
                raise CredentialsError(f"{path}:{number}: user {user!r} listed twice")
            users[user] = password
    return users


def _write_private(path: Path, text: str) -> None:
    """Write a secret file readable by its owner only (created 600, never world-readable in between)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)
    os.chmod(path, 0o600)


def role_credentials(directory: str | Path, program: str) -> Path:
    """``directory/<role>.cred`` of the role ``program`` (e.g. "ares sim") joins as (:data:`PROGRAM_ROLES`)."""
    role = PROGRAM_ROLES.get(program)
    if role is None:
        raise CredentialsError(f"{program} has no role in the access-control list: give --credentials FILE")
    return Path(directory) / f"{role}.cred"


def make_credentials(directory: Path, roles: Iterable[str] = ROLES, *, overwrite: bool = False,
                     keep: bool = False) -> dict[str, Path]:
    """A fresh random password per role: ``<role>.cred`` for each program and the router's
    ``users.txt``, all mode 600 in ``directory`` (made 700). Returns {role or 'dictionary': path}.
    ``keep``: a complete set already there (every role in the dictionary and its file matching it)
    is left as it is, so a deployment's start-up step can run on every start."""
    roles = list(roles)
    unknown = [r for r in roles if not _USER.match(r)]
    if unknown or not roles:
        raise CredentialsError(f"role names must be letters, digits, '_', '-' or '.': {unknown or 'none given'}")
    directory.mkdir(parents=True, exist_ok=True)
    os.chmod(directory, 0o700)
    dictionary = directory / DICTIONARY
    if dictionary.exists() and keep and not overwrite:
        users = read_dictionary(dictionary)
        for role in roles:
            path = directory / f"{role}.cred"
            if role not in users or not path.exists() or read_credentials(path) != (role, users[role]):
                raise CredentialsError(f"{directory}: an incomplete set ({path.name} missing or not the one in "
                                       f"{DICTIONARY}): pass --overwrite to replace every password")
        return {**{role: directory / f"{role}.cred" for role in roles}, "dictionary": dictionary}
    if dictionary.exists() and not overwrite:
        raise CredentialsError(f"{dictionary} exists: pass --overwrite to replace every password in {directory}")
    passwords = {role: secrets.token_urlsafe(24) for role in roles}  # 192 random bits, no ':' or line breaks
    out: dict[str, Path] = {}
    for role, password in passwords.items():
        out[role] = directory / f"{role}.cred"
        _write_private(out[role], f"{role}:{password}\n")
    _write_private(dictionary, "".join(f"{role}:{password}\n" for role, password in passwords.items()))
    out["dictionary"] = dictionary
    return out
