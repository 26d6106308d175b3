"""The ``ares`` command line as a person meets it: every command in the dispatch table has help
written for people and a version, flags parse the way they read, and mistakes get one clear line."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from io import StringIO

import pytest

from services.cli import COMMANDS, main
from shared.primitive import primitive_names
from shared.progress import slow_step
from tests.conftest import REPO


def run(capsys, *argv: str) -> tuple[int, str, str]:
    """``ares argv…`` in this process: (exit code, stdout, stderr)."""
    try:
        code = main(list(argv))
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_command_has_help_for_people_and_a_version(capsys, command):
    code, out, err = run(capsys, command, "--help")
    assert code == 0, err
    assert out.startswith(f"usage: ares {command}"), out[:200]
    description = out.split("\n\n")[1]
    assert "Config(" not in out and "<factory>" not in out, out[:400]  # no dataclass signature dump
    assert len(description.split()) >= 5, f"{command}: no description: {description!r}"
    assert "examples:" in out, f"{command} --help shows no example"
    for flag in ("--version", "--print-config", "--config"):
        assert flag in out
    code, out, _ = run(capsys, command, "--version")
    assert code == 0 and out.startswith(f"ares {command} ") and out.split()[-1][0].isdigit(), out


def test_help_shows_the_commands_own_options_first_then_the_shared_ones(capsys):
    _, out, _ = run(capsys, "sim", "--help")
    at = {name: out.index(text) for name, text in [("own", "\n  --rate-hz"), ("bus", "\nZenoh bus"),
                                                  ("connect", "\n  --connect"), ("service", "\nservice:\n"),
                                                  ("robot", "\n  --robot")]}
    assert at["own"] < at["bus"] < at["connect"] < at["service"] < at["robot"], at


def test_ares_alone_lists_every_command_and_has_a_version(capsys):
    code, out, _ = run(capsys)
    assert code == 0 and all(f"  {name} " in out for name in COMMANDS)
    code, out, _ = run(capsys, "--version")
    assert code == 0 and out.startswith("ares ") and out.split()[1][0].isdigit()
    assert run(capsys, "kick")[0] == 2


def print_config(capsys, *argv: str, env: dict[str, str] | None = None) -> dict:
    saved = dict(os.environ)
    os.environ.update(env or {})
    try:
        code, out, err = run(capsys, *argv, "--print-config")
    finally:
        os.environ.clear()
        os.environ.update(saved)
    assert code == 0, err
    return json.loads(out)


def test_flags_read_the_way_they_are_written(capsys):
    cfg = print_config(capsys, "perform", "--target", "0.56", "0.15", "1.47", "jab")  # options before the name
    assert cfg["primitive"] == "jab" and cfg["target"] == [0.56, 0.15, 1.47]
    cfg = print_config(capsys, "perform", "jab", "--connect", "tcp/10.0.0.1:7447", "--connect", "tcp/10.0.0.2:7447")
    assert cfg["connect"] == ["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"]  # both, not the last
    cfg = print_config(capsys, "record", "--keys", "robot/**", "mocap/**", "--listen")
    assert cfg["keys"] == ["robot/**", "mocap/**"] and cfg["listen"] == []
    cfg = print_config(capsys, "sim", env={"ARES_MODE": "client", "ARES_CONNECT": "tcp/zenoh:7447"})
    assert cfg["mode"] == "client" and cfg["connect"] == ["tcp/zenoh:7447"]
    # the commands that used to skip the shared loader read it too, with their defaults shown
    assert print_config(capsys, "demo", env={"ARES_ROUNDS": "3"})["rounds"] == 3
    assert print_config(capsys, "bench", "core", "--quick") == {"names": ["core"], "quick": True}
    code, out, _ = run(capsys, "demo", "--help")
    assert "(default: 0.5)" in out and "(default: tcp/127.0.0.1:7447)" in out


@pytest.mark.parametrize("argv, says", [
    (["perform", "--connect", "tcp/10.0.0.1:7447", "jab"], "give positional arguments first"),
    (["perform", "jab", "--target", "0.5", "0.1"], "expected 3 arguments"),
    (["classify"], f"give the primitives to classify ({', '.join(primitive_names())}, .json paths) or --all"),
    (["classify", "guard"], f"'guard' is an ares-posture file, not a primitive (primitives: {', '.join(primitive_names())})"),
    (["classify", "kick"], "no primitive 'kick'"),
    (["bench", "nope"], "no benchmark 'nope'"),
    (["warm", "kick"], "no primitive 'kick'"),
])
def test_a_mistake_gets_one_clear_line(capsys, argv, says):
    code, _, err = run(capsys, *argv)
    assert code == 2
    assert says in err, err
    assert "Traceback" not in err and "validation error" not in err and "Input should be" not in err, err


def test_a_slow_step_says_what_it_is_doing_and_a_fast_one_says_nothing():
    out = StringIO()
    with slow_step("compiling", after_s=0.05, stream=out):
        time.sleep(0.3)
    lines = out.getvalue().splitlines()
    assert lines[0] == "ares: compiling …" and lines[1].startswith("ares: compiling: done in ")
    quiet = StringIO()
    with slow_step("loading", after_s=5.0, stream=quiet):
        pass
    assert quiet.getvalue() == ""


def test_every_entry_point_shares_one_numba_cache(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    probe = "import shared, numba; print(numba.config.CACHE_DIR)"
    got = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, env=env, capture_output=True, text=True,
                         check=True).stdout.strip()
    assert got == str(REPO / ".cache" / "numba")
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "elsewhere")  # an explicit choice still wins
    got = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, env=env, capture_output=True, text=True,
                         check=True).stdout.strip()
    assert got == str(tmp_path / "elsewhere")
