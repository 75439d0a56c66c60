"""Every ``omnifit`` subcommand, one module per group: ``body``, ``data``, ``train``, ``eval``
(with ``leaderboard``), ``fit``.

Each module has ``register(subparsers)`` (``eval`` also ``register_leaderboard``), which adds its
commands and sets ``func`` on each; :mod:`omnifit.cli` imports only the module of the group named on
the command line. The modules import torch, trimesh, h5py, pyrender, ray, scipy and matplotlib inside
their handlers, never at module level (``tests/test_cli_startup.py``). They are the top layer of
docs/architecture.md: they may import every package, and nothing of the library imports them.
"""
