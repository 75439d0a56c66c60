"""``python -m omnifit ...``: the ``omnifit`` command (also what ``torchrun -m omnifit train ...`` runs on each process)."""

import sys

from omnifit.cli import main

if __name__ == "__main__":
    sys.exit(main())
