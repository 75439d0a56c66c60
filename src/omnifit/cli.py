"""The ``omnifit`` command: one entry point, subcommands contributed by each package.

Each package module listed in ``GROUPS`` exposes ``register(subparsers)``, which adds
its commands to the group's sub-parser and sets ``func`` on each; the function gets
the parsed arguments and returns an exit code. This module is the only place that
knows all packages.
"""

from __future__ import annotations

import argparse
import importlib
import sys

GROUPS: dict[str, tuple[str, tuple[str, ...]]] = {
    "body": ("body models: info, export, landmarks, build-open", ("omnifit_data.body.cli",)),
    "data": ("synthetic samples and HDF5 shards", ("omnifit_data.synth.cli", "omnifit_data.shards.cli")),
    "fit": ("fit SMPL-X to landmarks or scans", ("omnifit_model.fitting.cli",)),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="omnifit", description="OmniFit: fit SMPL-X to 3D clothed humans.")
    top = parser.add_subparsers(dest="group", metavar="GROUP", required=True)
    for group, (help_text, modules) in GROUPS.items():
        gp = top.add_parser(group, help=help_text)
        sub = gp.add_subparsers(dest="command", metavar="COMMAND", required=True)
        for mod_name in modules:
            try:
                mod = importlib.import_module(mod_name)
            except ModuleNotFoundError as e:
                if e.name and mod_name.startswith(e.name):
                    continue  # that part is not built yet
                raise
            mod.register(sub)
    demo = top.add_parser("demo", help="the main job on the embedded default model")
    demo.add_argument("--out", default="runs/demo", help="output folder (default: runs/demo)")
    demo.set_defaults(func=_run_demo)
    return parser


def _run_demo(args: argparse.Namespace) -> int:
    from omnifit.demo import run_demo

    return run_demo(args.out)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (FileNotFoundError, ValueError, KeyError) as e:
        print(f"omnifit: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
