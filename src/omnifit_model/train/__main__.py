"""``python -m omnifit_model.train landmarks ...`` (what ``torchrun`` runs): the same parser as ``omnifit train``."""

import argparse
import sys

from omnifit_model.train.cli import register


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="omnifit_model.train")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
