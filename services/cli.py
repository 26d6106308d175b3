"""``ares``: one console script, one subcommand per tool. Each entry names ``module:function``;
the function takes the remaining argv and returns an exit code. Modules load only when used.

Run: ``ares --help`` · ``ares <command> --help`` · ``ares --version``
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence

#: subcommand -> (entry point, one-line help). Add a line here for every new tool: the CLI and
#: compose tests enumerate this table.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("services.demo.main:main", "run the whole system on this machine and show what was recognized"),
    "router": ("services.router.main:main", "run a Zenoh router (the meeting point of every service)"),
    "bench": ("services.bench:main", "run the benchmarks and print their JSON figures"),
    "classify": ("services.classifier.main:main", "recognize one primitive, online, in every joint stream"),
    "watch": ("services.watch.main:main", "live table of recognition results (one row per stream x primitive)"),
    "controller": ("services.controller.main:main", "run the behavior-based controller (performs primitives on command)"),
    "perform": ("services.perform.main:main", "ask the controller to perform a primitive; print the reply (and --wait for the end)"),
    "sim": ("services.simulator.main:main", "simulate Ares in MuJoCo (joint_commands in, joint_states out)"),
    "record": ("services.recorder.main:main", "record the bus into MCAP (Foxglove, ROS 2) and Rerun"),
    "recover": ("services.recover.main:main", "rewrite an unfinished MCAP file (writer killed) into a valid one"),
    "replay": ("services.replayer.main:main", "replay human mocap (BVH, ASF/AMC) or a recording (.mcap) as joint states"),
    "fit": ("services.fit.main:main", "build a primitive file from segments of human mocap files"),
    "eval": ("services.eval.main:main", "reproduce Table I: datasets, every recognizer model, DTW baseline, report + plots"),
    "predict": ("services.predictor.main:main", "predict the rest of recognized movements (fitted parameters, trajectory, end position)"),
    "imitate": ("services.imitator.main:main", "perform back the movements seen on a stream (--stream SOURCE/STREAM)"),
    "warm": ("services.warm:main", "compile the numba kernels and build the recognition tables ahead of the first start"),
    "screenshot": ("services.screenshot:main", "save a picture of a Rerun recording (headless viewer)"),
    "credentials": ("services.credentials.main:main", "make the Zenoh users and passwords of a deployment (docs/security.md)"),
    "up": ("services.up.main:up", "start the stack and restart any service that dies (foreground; --detach)"),
    "down": ("services.up.main:down", "stop the stack `ares up` started"),
    "status": ("services.up.main:status", "list the services `ares up` runs: pid, alive, restarts (--json)"),
}


def _usage() -> str:
    width = max(map(len, COMMANDS))
    lines = ["usage: ares <command> [options]", "",
             "Perform and recognize free-space movements of the Ares humanoid (Drumwright & Matarić).", "",
             "commands:"]
    lines += [f"  {name:<{width}}  {help_}" for name, (_, help_) in sorted(COMMANDS.items())]
    lines += ["", "Every command takes --help, --version, --config FILE.toml and --print-config;",
              "settings also come from ARES_<SETTING> environment variables. See README.md."]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0
    if args[0] == "--version":
        from shared.config import version

        print(f"ares {version()}")
        return 0
    name, rest = args[0], args[1:]
    if name not in COMMANDS:
        print(f"ares: unknown command {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    module_name, func_name = COMMANDS[name][0].split(":")
    from shared.progress import slow_step  # also sets the one numba cache (shared/__init__.py)

    # Importing a command loads its numba kernels: compiled on the first run on a machine.
    with slow_step(f"loading `ares {name}` (the first run on a machine compiles its numba kernels, cached in "
                   f"{_cache_dir()})", after_s=6.0):
        func = getattr(importlib.import_module(module_name), func_name)
    return int(func(rest) or 0)


def _cache_dir() -> str:
    from shared import NUMBA_CACHE_DIR

    return str(NUMBA_CACHE_DIR)


if __name__ == "__main__":
    sys.exit(main())
