"""Policy networks ``u = phi(X [, t]; Theta)``: one output per actuator.

A policy takes one state of shape ``(n_channels, *grid.shape)`` and the normalised time
``t / T`` in [0, 1] (ignored unless ``use_time``) and returns ``(n_outputs,)`` values; the
actuation gain turns them into physical controls. Weights use Xavier (Glorot uniform)
initialisation, biases zero, as in the paper; parameters take JAX's default float type (float32,
or float64 under ``jax.enable_x64``).

* :class:`MLP` — a fully connected ReLU network on the flattened state (and optionally ``t``);
* :class:`CNN` — convolutions and max-pools, then the same dense head (paper §8.2);
* :class:`ModalMLP` — the dense head on the coefficients of the state's lowest spatial modes;
* :class:`TimeVaryingAffine` — ``u = K_n vec(X) + k_n``, one gain per step (the LQR's form).
"""

from stso_jax.policies.affine import TimeVaryingAffine
from stso_jax.policies.cnn import CNN
from stso_jax.policies.mlp import MLP
from stso_jax.policies.modal import ModalMLP

__all__ = ["CNN", "MLP", "ModalMLP", "TimeVaryingAffine"]
