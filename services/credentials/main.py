"""``ares credentials DIR``: a fresh random password for every role of the deployment's access-control
list (docs/security.md): ``DIR/<role>.cred`` for each program (``--credentials DIR/<role>.cred``) and
``DIR/users.txt`` for the router (``ares router --users DIR/users.txt``), all mode 600, DIR mode 700.
Prints which file is whose; the passwords are only in the files.

Run: ``ares credentials deploy/secrets`` · ``ares credentials deploy/secrets --roles simulator controller operator``
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from shared.config import ConfigError, load_config
from shared.credentials import ROLES, CredentialsError, make_credentials


@dataclass
class CredentialsConfig:
    """Make the Zenoh users and passwords of a deployment.

    A random password per role of the access-control list in deploy/zenoh-router.json5:
    DIR/<role>.cred (one line user:password) for each program's --credentials, and DIR/users.txt
    for the router's --users; all mode 600 (docs/security.md).

    examples:
      ares credentials deploy/secrets
      ares credentials deploy/secrets --roles simulator controller operator --overwrite
      ares credentials /run/secrets/ares --keep      # compose.yaml's credentials step
    """

    directory: str = field(default="", metadata={"help": "where to write them (e.g. deploy/secrets, git-ignored)",
                                                 "positional": True})
    roles: list[str] = field(default_factory=lambda: list(ROLES), metadata={
        "help": f"roles to make a user for (default all: {', '.join(ROLES)})"})
    overwrite: bool = field(default=False, metadata={"help": "replace the passwords of an existing directory"})
    keep: bool = field(default=False, metadata={
        "help": "leave a complete existing set as it is (exit 0): a start-up step that runs every time, as in compose.yaml"})

    def __post_init__(self) -> None:
        if not self.directory:
            raise ConfigError("give the directory to write into, e.g. ares credentials deploy/secrets")
        unknown = [r for r in self.roles if r not in ROLES]
        if unknown:
            raise ConfigError(f"unknown roles {unknown}: the access-control list knows {', '.join(ROLES)}")


def main(argv: Sequence[str] | None = None) -> int:
    cfg = load_config(CredentialsConfig, argv, prog="ares credentials")
    try:
        files = make_credentials(Path(cfg.directory), cfg.roles, overwrite=cfg.overwrite, keep=cfg.keep)
    except (CredentialsError, OSError) as exc:
        print(f"ares credentials: {exc}", file=sys.stderr)
        return 2
    for role, path in files.items():
        print(f"{role:>11}: {path}" + ("  (the router's --users)" if role == "dictionary" else f"  ({ROLES[role]})"))
    print(json.dumps({role: str(path) for role, path in files.items()}))
    return 0
