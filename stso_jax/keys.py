"""The key streams of a run, all derived from its integer seed.

    root        = key(seed)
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


def root_key(seed: int) -> jax.Array:
    """``key(seed)`` with both 32-bit words of the seed (``0 <= seed < 2^63``): Threefry's key
    ``(seed >> 32, seed mod 2^32)``, what ``jax.random.key(seed)`` gives with 64-bit integers
    on. Without them JAX keeps the low word only, so that seeds ``2^32`` apart would share
    every stream; below ``2^32`` it is ``jax.random.key(seed)`` itself."""
    seed = int(seed)
    if seed < 2**32:
        return jax.random.key(seed)
    return jax.random.wrap_key_data(np.array([seed >> 32, seed % 2**32], np.uint32))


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
