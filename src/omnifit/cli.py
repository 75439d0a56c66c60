"""The ``omnifit`` command: one entry point, the subcommands in :mod:`omnifit.commands`.

Each module listed in ``GROUPS`` exposes ``register(subparsers)`` (or the function named
after a colon, ``"omnifit.commands.eval:register_leaderboard"``), which adds its commands to the
group's sub-parser and sets ``func`` on each; the function gets the parsed arguments and returns an
exit code. This module is the only place that knows all packages.

Start-up stays well under a second because nothing heavy is imported to build the parser:

* only the group named on the command line is imported (``omnifit --help`` imports no group);
* a group whose module does not exist (a part not built yet) is left out, found without importing it;
* a command module imports torch, trimesh, h5py, pyrender, ray, scipy and matplotlib inside its
  handlers, never at module level (``tests/test_cli_startup.py`` holds every group to it).

Errors take one path (:func:`main`): an expected failure (a ``ValueError``, a missing or
unwritable file, a refused pickle, a truncated archive, bad YAML, ...) prints one line
``omnifit: error: ...`` and exits with 2; ``--debug`` shows the traceback instead. Ctrl-C and
SIGTERM stop a command cleanly and exit with 130 and 143 (128 + the signal number).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import signal
import sys
from pathlib import Path

#: group -> (help, modules). A module is "pkg.mod" (its ``register``) or "pkg.mod:function".
#: ``fit`` moves to omnifit.commands.fit; until then it is the fitting package's own command module.
#: Adding a group is one line here; a group whose modules are all absent does not appear.
GROUPS: dict[str, tuple[str, tuple[str, ...]]] = {
    "body": ("body models: info, export, landmarks, build-open", ("omnifit.commands.body",)),
    "data": ("synthetic samples and HDF5 shards", ("omnifit.commands.data",)),
    "fit": ("fit SMPL-X to landmarks or scans", ("omnifit.commands.fit",)),
    "train": ("train the landmark network", ("omnifit.commands.train",)),
    "eval": ("standardized evaluation runs", ("omnifit.commands.eval",)),
    "leaderboard": ("the store of evaluation runs", ("omnifit.commands.eval:register_leaderboard",)),
}

#: exit codes
EXIT_ERROR = 2
EXIT_SIGINT = 128 + signal.SIGINT  # 130
EXIT_SIGTERM = 128 + signal.SIGTERM  # 143


def _module_exists(mod_name: str) -> bool:
    """Whether ``pkg.sub.mod`` exists, found without importing any of it (parents included)."""
    top, _, rest = mod_name.partition(".")
    try:
        spec = importlib.util.find_spec(top)
    except (ImportError, ValueError):
        return False
    if spec is None:
        return False
    if not rest:
        return True
    parts = rest.split(".")
    for base in spec.submodule_search_locations or ():
        p = Path(base).joinpath(*parts[:-1])
        if (p / f"{parts[-1]}.py").is_file() or (p / parts[-1] / "__init__.py").is_file():
            return True
    return False


def available_groups() -> dict[str, tuple[str, tuple[str, ...]]]:
    """The groups of ``GROUPS`` with at least one module present, each with its present modules."""
    out = {}
    for group, (help_text, modules) in GROUPS.items():
        present = tuple(m for m in modules if _module_exists(m.partition(":")[0]))
        if present:
            out[group] = (help_text, present)
    return out


def _register(mod_spec: str, sub: argparse._SubParsersAction) -> None:
    mod_name, _, func = mod_spec.partition(":")
    mod = importlib.import_module(mod_name)
    getattr(mod, func or "register")(sub)


def _chosen_group(argv: list[str], groups) -> str | None:
    """The group named on the command line (the first word that is not an option), if any."""
    for a in argv:
        if a == "--":
            return None
        if not a.startswith("-"):
            return a if a in groups else None
    return None


def build_parser(argv: list[str] | None = None, full: bool = False) -> argparse.ArgumentParser:
    """The ``omnifit`` parser. Only the group named in ``argv`` gets its commands (``full``: every group)."""
    parser = argparse.ArgumentParser(prog="omnifit", description="OmniFit: fit SMPL-X to 3D clothed humans.",
                                     epilog="Expected failures print one line 'omnifit: error: ...' and exit with 2; "
                                            "Ctrl-C exits with 130, SIGTERM with 143.")
    parser.add_argument("--debug", action="store_true", help="show the full traceback of an error")
    top = parser.add_subparsers(dest="group", metavar="GROUP", required=True)
    groups = available_groups()
    chosen = _chosen_group(sys.argv[1:] if argv is None else argv, groups)
    for group, (help_text, modules) in groups.items():
        gp = top.add_parser(group, help=help_text, description=help_text)
        if full or group == chosen:
            sub = gp.add_subparsers(dest="command", metavar="COMMAND", required=True)
            for mod_spec in modules:
                _register(mod_spec, sub)
    demo = top.add_parser("demo", help="the main job on the embedded default model")
    demo.add_argument("--out", default="runs/demo", help="output folder (default: runs/demo)")
    demo.set_defaults(func=_run_demo)
    return parser


def _run_demo(args: argparse.Namespace) -> int:
    from omnifit.demo import run_demo

    return run_demo(args.out)


def _sigterm(signum, frame) -> None:
    from omnifit_data.workers import Interrupted

    raise Interrupted(signum)


def main(argv: list[str] | None = None) -> int:
    from omnifit_data.errors import EXPECTED, describe

    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    if not hasattr(args, "func"):  # a group without commands
        parser.parse_args([*argv, "--help"])
    debug = args.debug or os.environ.get("OMNIFIT_DEBUG") == "1"
    old = signal.getsignal(signal.SIGTERM)
    in_main_thread = _in_main_thread()
    if in_main_thread:
        signal.signal(signal.SIGTERM, _sigterm)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt as e:  # Ctrl-C, or SIGTERM (omnifit_data.workers.Interrupted)
        if debug:
            raise
        signum = getattr(e, "signum", signal.SIGINT)
        if not getattr(e, "reported", False):  # a command may have said how to resume
            print(f"omnifit: stopped by {signal.Signals(signum).name}", file=sys.stderr)
        return EXIT_SIGTERM if signum == signal.SIGTERM else EXIT_SIGINT
    except EXPECTED as e:
        if debug:
            raise
        print(f"omnifit: error: {describe(e)}", file=sys.stderr)
        return EXIT_ERROR
    finally:
        if in_main_thread:
            signal.signal(signal.SIGTERM, old)


def _in_main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


if __name__ == "__main__":
    sys.exit(main())
