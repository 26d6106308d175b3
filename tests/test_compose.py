"""compose.yaml and the Dockerfile, checked without a container engine (there is none here or on
CI): every command is an `ares` entry point whose flags and environment parse (each command's own
--print-config), every service is a client of the router, every mounted file exists and parses,
the router runs the access-controlled config with the users the credentials step makes (run here
for real), every service joins as its role, and the image installs the pinned dependencies and
warms the caches with real commands."""

from __future__ import annotations

import json
import os
import re
import shlex
from importlib.metadata import version
from pathlib import Path

import pytest
import yaml
import zenoh

from services.cli import COMMANDS, main
from shared.credentials import DICTIONARY, ROLES, make_credentials, read_credentials, read_dictionary
from tests.conftest import REPO

COMPOSE = REPO / "compose.yaml"
DOCKERFILE = REPO / "Dockerfile"
ROUTER = "zenoh"
CREDENTIALS = "credentials"  # the one-off step that makes the passwords before the router starts
SECRETS = "/run/secrets/ares"  # where the router and every service see them
# the role each service's command joins as (deploy/zenoh-router.json5's subjects)
ROLE_OF = {"sim": "simulator", "controller": "controller", "classify": "classifier", "record": "recorder",
           "replay": "replayer", "watch": "observer", "perform": "operator"}
_VARIABLE = re.compile(r"\$\$|\$\{(\w+)(?:(:?[-?])([^}]*))?\}|\$(\w+)")


def interpolate(value, env: dict[str, str]):
    """Compose's variable interpolation: ${VAR}, ${VAR:-default}, ${VAR-default}, $VAR, $$."""
    if isinstance(value, dict):
        return {k: interpolate(v, env) for k, v in value.items()}
    if isinstance(value, list):
        return [interpolate(v, env) for v in value]
    if not isinstance(value, str):
        return value

    def one(m: re.Match) -> str:
        if m.group(0) == "$$":
            return "$"
        name, op, default = m.group(1) or m.group(4), m.group(2), m.group(3)
        if op == ":-":
            return env.get(name) or default
        if op == "-":
            return env.get(name, default)
        if op in (":?", "?"):
            raise AssertionError(f"compose.yaml requires ${name}: {default}")
        return env.get(name, "")

    return _VARIABLE.sub(one, value)


@pytest.fixture(scope="module")
def compose() -> dict:
    return interpolate(yaml.safe_load(COMPOSE.read_text()), {})  # the defaults, as `docker compose up` with no .env


def project_services(compose: dict) -> dict[str, dict]:
    """The services of the project image, without the credentials step."""
    return {name: s for name, s in compose["services"].items() if "build" in s and name != CREDENTIALS}


@pytest.fixture(scope="module")
def secrets(tmp_path_factory) -> Path:
    """A set as the credentials step makes it, here, for the services' --print-config to read."""
    folder = tmp_path_factory.mktemp("secrets")
    make_credentials(folder)
    return folder


def local(env: dict[str, str], secrets: Path) -> dict[str, str]:
    """A service's environment with its credentials folder (the container's SECRETS) made local."""
    assert env.get("ARES_CREDENTIALS_DIR") == SECRETS, env
    return {**env, "ARES_CREDENTIALS_DIR": str(secrets)}


def environment(service: dict) -> dict[str, str]:
    env = service.get("environment") or {}
    if isinstance(env, list):
        env = dict(item.split("=", 1) for item in env)
    return {k: str(v) for k, v in env.items()}


def source_of(spec: str) -> str:
    return spec.split(":")[0]


def secrets_folder(compose: dict) -> Path:
    """The host folder the credentials step writes the passwords into."""
    (folder, target), = volumes(compose["services"][CREDENTIALS])
    assert target == SECRETS
    return folder


def volumes(service: dict) -> list[tuple[Path, str]]:
    """(host path, container path) of every bind mount (short syntax SRC:DST[:MODE])."""
    out = []
    for spec in service.get("volumes") or []:
        source, target = spec.split(":")[:2]
        out.append(((COMPOSE.parent / source).resolve(), target))
    return out


def resolved_config(capsys, monkeypatch, command: list[str], env: dict[str, str]) -> dict:
    """What the container's `ares <command>` would run with: its --print-config, in its environment."""
    for key in [k for k in os.environ if k.startswith("ARES_") and k != "ARES_MOCAP_DIR"]:
        monkeypatch.delenv(key)
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    with pytest.raises(SystemExit) as done:
        main([*command, "--print-config"])
    captured = capsys.readouterr()
    assert done.value.code == 0, f"ares {shlex.join(command)}: {captured.err}"
    return json.loads(captured.out)


def test_every_service_runs_a_real_command_as_a_client_of_the_router(compose, capsys, monkeypatch, secrets):
    services = project_services(compose)
    assert {"simulator", "controller", "recorder", "replayer"} <= set(services)
    for name, service in services.items():
        command = service["command"]
        assert command[0] in COMMANDS, f"{name}: {command[0]!r} is not an ares command"
        cfg = resolved_config(capsys, monkeypatch, command, local(environment(service), secrets))
        assert cfg["mode"] == "client" and cfg["connect"] == [f"tcp/{ROUTER}:7447"], (name, cfg)
        assert cfg["credentials"] == str(secrets / f"{ROLE_OF[command[0]]}.cred"), (name, cfg)  # joins as its role
        assert f"{secrets_folder(compose)}:{SECRETS}:ro" in [
            spec.replace(source_of(spec), str(secrets_folder(compose)), 1) for spec in service["volumes"]], name
        assert service["depends_on"] == [ROUTER]
        expected = "unless-stopped" if not service.get("profiles") else {"replay": "on-failure", "tools": "no"}[
            service["profiles"][0]]
        assert service["restart"] == expected, name
        assert service["image"] == f"ares-primitives:{version('ares-primitives')}"
    classifiers = [s for s in services.values() if s["command"][0] == "classify"]
    assert len(classifiers) == 1  # one process hosts every primitive (docs/classifier-service.md)
    cfg = resolved_config(capsys, monkeypatch, classifiers[0]["command"], local(environment(classifiers[0]), secrets))
    assert cfg["all"] and cfg["primitive"] == []  # every primitive in models/primitives, none left out
    # scalable: replicas (docker compose up --scale) share the streams; unique per container: host-pid
    assert cfg["group"] == "classifiers" and cfg["instance"] is None
    # `docker compose run --rm ares perform jab …` asks as the operator
    cfg = resolved_config(capsys, monkeypatch, ["perform", "jab"], local(environment(services["ares"]), secrets))
    assert cfg["credentials"] == str(secrets / "operator.cred")


def test_the_router_is_the_official_image_with_its_config_mounted_and_bound_to_loopback(compose):
    router = compose["services"][ROUTER]
    image, tag = router["image"].split(":")
    assert image == "eclipse/zenoh" and tag == version("eclipse-zenoh")  # the same Zenoh as the services
    assert router["restart"] == "unless-stopped"
    (config, target), secrets = volumes(router)
    assert router["command"][:2] == ["-c", target]
    conf = zenoh.Config.from_file(str(config))  # exists and parses as a Zenoh config
    assert json.loads(conf.get_json("mode")) == "router"
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    listen = json.loads(conf.get_json("listen/endpoints"))
    (port,) = router["ports"]
    host, host_port, container_port = port.split(":")
    assert host == "127.0.0.1" and host_port == container_port == "7447"  # this host only, unless configured
    assert any(ep.endswith(f":{container_port}") for ep in listen), listen
    bound = interpolate(yaml.safe_load(COMPOSE.read_text()), {"ARES_ROUTER_BIND": "0.0.0.0"})
    assert bound["services"][ROUTER]["ports"] == ["0.0.0.0:7447:7447"]


def test_the_router_authenticates_every_program_with_the_users_the_credentials_step_makes(compose, tmp_path, capsys):
    """Secure by default: the router runs deploy/zenoh-router.json5 (passwords, access control,
    default deny) with the dictionary the credentials step writes before it starts; the step, run
    here for real, makes a password per role the first time and keeps the set on every later start."""
    router, step = compose["services"][ROUTER], compose["services"][CREDENTIALS]
    (config, _), (secrets, target) = volumes(router)
    assert config == REPO / "deploy" / "zenoh-router.json5" and (secrets, target) == (secrets_folder(compose), SECRETS)
    assert router["volumes"][1].endswith(":ro")  # the router only reads the passwords
    conf = zenoh.Config.from_file(str(config))
    for flag in router["command"][2:]:  # zenohd's --cfg=KEY:VALUE, VALUE in JSON5, applied as zenohd does
        key, value = flag.removeprefix("--cfg=").split(":", 1)
        conf.insert_json5(key, value)
    access = json.loads(conf.get_json("access_control"))
    assert access["enabled"] is True and access["default_permission"] == "deny"
    assert {s["id"] for s in access["subjects"]} == set(ROLES) >= set(ROLE_OF.values())
    dictionary = json.loads(conf.get_json("transport/auth/usrpwd/dictionary_file"))
    assert dictionary == f"{SECRETS}/{DICTIONARY}"
    assert router["depends_on"] == {CREDENTIALS: {"condition": "service_completed_successfully"}}
    assert step["restart"] == "no" and "depends_on" not in step and step["image"] == compose["services"]["simulator"]["image"]
    command = step["command"]
    assert command[0] == "credentials" and command[1] == SECRETS and "--keep" in command
    # the step, for real, into a local folder: a complete set, then the same set again
    local_secrets = tmp_path / "secrets"
    assert main([command[0], str(local_secrets), *command[2:]]) == 0
    first = read_dictionary(local_secrets / DICTIONARY)
    assert set(first) == set(ROLES) and all(read_credentials(local_secrets / f"{r}.cred") == (r, first[r]) for r in ROLES)
    assert main([command[0], str(local_secrets), *command[2:]]) == 0  # a second `docker compose up`
    assert read_dictionary(local_secrets / DICTIONARY) == first
    (local_secrets / "observer.cred").unlink()  # a broken set is an error, not silently half-replaced
    assert main([command[0], str(local_secrets), *command[2:]]) == 2
    assert "incomplete" in capsys.readouterr().err


def test_mounted_paths_exist_and_the_recorder_writes_into_its_volume(compose, capsys, monkeypatch, secrets):
    services = project_services(compose)
    for name, service in services.items():
        for source, target in volumes(service):
            if source == secrets_folder(compose):
                continue  # made by the credentials step (compose creates a missing bind folder)
            assert source.exists(), f"{name}: {source} (mounted at {target}) does not exist"
    recorder = services["recorder"]
    cfg = resolved_config(capsys, monkeypatch, recorder["command"], local(environment(recorder), secrets))
    mcap_dir = (Path("/app") / cfg["mcap"]).parent  # the image's WORKDIR is /app
    assert any(str(mcap_dir) == target for _, target in volumes(recorder)), (cfg["mcap"], volumes(recorder))
    replayer = services["replayer"]
    (mocap, target), _ = volumes(replayer)
    played = replayer["command"][1]
    assert played.startswith(target + "/") and (mocap / played[len(target) + 1:]).is_file(), played


def dockerfile() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) of the Dockerfile, continuation lines joined, comments dropped."""
    text = re.sub(r"\\\n", " ", DOCKERFILE.read_text())
    return [(line.split(None, 1)[0].upper(), line.split(None, 1)[1]) for line in text.splitlines()
            if line.strip() and not line.lstrip().startswith("#")]


def test_the_image_installs_the_pinned_dependencies_copies_what_runs_and_warms_the_caches():
    steps = dockerfile()
    froms = [args for op, args in steps if op == "FROM"]
    assert len(froms) == 1 and re.fullmatch(r"python:3\.11(\.\d+)?-slim(-\w+)?", froms[0]), froms
    workdir = [args for op, args in steps if op == "WORKDIR"]
    assert workdir == ["/app"]
    runs = " && ".join(args for op, args in steps if op == "RUN")
    assert "pip install -c constraints.txt" in runs  # exactly the pinned versions
    copied = [args.split() for op, args in steps if op == "COPY"]
    for *sources, _ in copied:
        for source in sources:
            assert (REPO / source).exists(), f"COPY {source}: not in the repository"
    needed = {"shared", "services", "models", "pyproject.toml", "constraints.txt"}
    assert needed <= {s for *sources, _ in copied for s in sources}
    warm = re.findall(r"\bares (\w+)", runs)
    assert warm == ["warm"] and "warm" in COMMANDS  # the numba cache and tables, built at build time
    entry = [json.loads(args) for op, args in steps if op == "ENTRYPOINT"]
    assert entry == [["ares"]]  # compose's commands are `ares` subcommands
    ignored = (REPO / ".dockerignore").read_text().split()
    assert {".venv", ".cache", "recordings", ".git"} <= set(ignored)  # no local caches or data in the image
