"""The key streams of a run, all derived from its integer seed.

    root        = key(seed)                             (all 64 bits of the seed)
    init        = fold_in(root, 0)                      design initialisation
    train(i)    = fold_in(fold_in(root, 1), i)          rollouts of iteration i
    eval(s)     = fold_in(fold_in(root, 2), s)          held-out evaluation, evaluation seed s
    validation  = fold_in(root, 3)                      periodic evaluation during training
    start(k)    = fold_in(fold_in(root, 4), k), k >= 1  initial design of screened start k
                                                        (start 0 is init)

The training key of iteration ``i`` is a function of ``i`` alone, so a run resumed from a
checkpoint at iteration ``k`` draws exactly the noise an uninterrupted run draws; evaluation
never sees a training key (``fold_in`` of distinct stream indices gives independent keys).
"""

from __future__ import annotations

import jax
import numpy as np

INIT, TRAIN, EVALUATION, VALIDATION, STARTS = 0, 1, 2, 3, 4


def root_key(seed) -> jax.Array:
    """``jax.random.key(seed)``, with 64-bit integers on for an integer seed of ``2^32`` or
    more (up to ``2^63 - 1``): without them JAX keeps a seed's low 32 bits, and seeds ``2^32``
    apart would share every stream. A traced seed (``vmap`` over seeds) is JAX's as it is."""
    if isinstance(seed, int | np.integer) and not 0 <= int(seed) < 2**32:
        with jax.enable_x64(True):
            return jax.random.key(int(seed))
    return jax.random.key(seed)


def init_key(seed: int) -> jax.Array:
    """Key of the initial design."""
    return jax.random.fold_in(root_key(seed), INIT)


def train_key(seed: int, iteration) -> jax.Array:
    """Key of the rollouts of iteration ``iteration`` (an int or a traced integer scalar)."""
    return jax.random.fold_in(jax.random.fold_in(root_key(seed), TRAIN), iteration)


def evaluation_key(seed: int, eval_seed: int = 0) -> jax.Array:
    """Key of a held-out evaluation (``stso eval --seed eval_seed``)."""
    return jax.random.fold_in(jax.random.fold_in(root_key(seed), EVALUATION), eval_seed)


def validation_key(seed: int) -> jax.Array:
    """Key of the periodic evaluations during training (the same noise at every evaluation)."""
    return jax.random.fold_in(root_key(seed), VALIDATION)


def start_key(seed: int, start: int) -> jax.Array:
    """Key of the initial design of start ``start`` of a screened run
    (``TrainConfig.starts``); start 0 is the run's own :func:`init_key`."""
    if start == 0:
        return init_key(seed)
    return jax.random.fold_in(jax.random.fold_in(root_key(seed), STARTS), start)
