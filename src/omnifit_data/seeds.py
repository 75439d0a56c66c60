"""The seed rule: what sample *i* of a data config is drawn from, from (root seed, *i*) only.

* :func:`sample_seed` gives sample *i* its integer seed (the generator's only source of randomness);
* :func:`component_of` picks sample *i*'s mix component in a config with ``mix:`` (a weighted set of
  synthesis configs), from its own stream, so that adding a component never changes any seed.

Any number of workers, in any order, on any machine, produce the same samples. Every manifest records
the rule as text (:func:`seed_rule`). Evaluation splits draw from a disjoint range of seeds
(:mod:`omnifit_eval.datasets.synthetic`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["SEED_RULE", "MIX_RULE", "sample_seed", "component_of", "seed_rule"]

SEED_RULE = ("seed_i = SeedSequence([root_seed, i]).generate_state(1, uint64)[0] >> 1 "
             "(numpy.random.SeedSequence; a 63-bit int that depends on (root_seed, i) only)")
MIX_RULE = ("mix component_i = component_of(root_seed, i, weights): "
            "the first c with u < cumsum(w)/sum(w), u = default_rng(SeedSequence([root_seed, i, 1])).random()")


def sample_seed(root_seed: int, index: int) -> int:
    """Seed of sample ``index`` under root seed ``root_seed`` (see :data:`SEED_RULE`): an int in ``[0, 2**63)``."""
    if root_seed < 0 or index < 0:
        raise ValueError(f"seed rule needs root_seed >= 0 and index >= 0, got {root_seed}, {index}")
    state = np.random.SeedSequence([int(root_seed), int(index)]).generate_state(1, np.uint64)[0]
    return int(state) >> 1


def component_of(root_seed: int, index: int, weights: Sequence[float]) -> int:
    """Mix component of sample ``index`` (see :data:`MIX_RULE`): from (root seed, index) only."""
    u = np.random.default_rng(np.random.SeedSequence([int(root_seed), int(index), 1])).random()
    c = np.cumsum(np.asarray(weights, dtype=np.float64))
    return int(min(np.searchsorted(c / c[-1], u, side="right"), len(c) - 1))


def seed_rule(mixed: bool) -> str:
    """The rule as a manifest records it: :data:`SEED_RULE`, and :data:`MIX_RULE` for a config with ``mix:``."""
    return SEED_RULE + (f"; {MIX_RULE}" if mixed else "")
