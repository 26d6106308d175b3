"""``ares``: one console script, one subcommand per tool. Each entry names ``module:function``;
the function takes the remaining argv and returns an exit code. Modules load only when used.

Run: ``ares --help`` · ``ares <command> --help``
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence

#: subcommand -> (entry point, one-line help). Add a line here for every new tool.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("services.demo.main:main", "run the end-to-end demo"),
    "router": ("services.router.main:main", "run a Zenoh router on loopback (what the demo connects through)"),
    "bench": ("services.bench:main", "run the benchmarks and print their JSON figures"),
    "classify": ("services.classifier.main:main", "run the online classifier of one primitive over every joint stream"),
    "watch": ("services.watch.main:main", "live table of recognition results (one row per stream x primitive)"),
    "controller": ("services.controller.main:main", "run the behavior-based controller (performs primitives on command)"),
    "perform": ("services.perform.main:main", "ask the controller to perform a primitive; print the reply (and --wait for the end)"),
    "sim": ("services.simulator.main:main", "run the Ares MuJoCo simulator (joint_commands in, joint_states out)"),
    "record": ("services.recorder.main:main", "record the bus into MCAP and Rerun (.rrd / live viewer)"),
    "recover": ("services.recover.main:main", "rewrite an unfinished MCAP file (writer killed) into a valid one"),
    "replay": ("services.replayer.main:main", "replay a mocap file (BVH, ASF/AMC) as Ares joint states on mocap/{stream}/joint_states"),
    "fit": ("services.fit.main:main", "fit a primitive file from segments of human mocap files (e.g. the punch)"),
    "eval": ("services.eval.main:main", "reproduce Table I: datasets, every recognizer model, DTW baseline, report + plots"),
    "predict": ("services.predictor.main:main", "predict the rest of recognized movements (fitted parameters, trajectory, end position)"),
    "imitate": ("services.imitator.main:main", "perform back the movements seen on a stream (--stream SOURCE/STREAM)"),
}


def _usage() -> str:
    width = max(map(len, COMMANDS))
    lines = ["usage: ares <command> [options]", "", "commands:"]
    lines += [f"  {name:<{width}}  {help_}" for name, (_, help_) in sorted(COMMANDS.items())]
    lines += ["", "Run 'ares <command> --help' for a command's options."]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0
    name, rest = args[0], args[1:]
    if name not in COMMANDS:
        print(f"ares: unknown command {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    module_name, func_name = COMMANDS[name][0].split(":")
    func = getattr(importlib.import_module(module_name), func_name)
    return int(func(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
