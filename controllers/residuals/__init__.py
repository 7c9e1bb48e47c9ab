"""Learned residuals and their registry (:data:`RESIDUALS`).

All are ``torch.nn.Module`` with ``forward(x [B, 5], u [B, 2])`` (and ``t`` when ``uses_time``, the
ground's grade and bank ``[B, 2]`` with ``car`` inputs: :mod:`controllers.residuals.inputs`):

- ``icode``: ẋ_res = f_θ(φ(x)) + Σ_j g_θ,j(φ(x)) u_j — input-affine by construction (paper Eq. 10).
- ``node``: ẋ_res = h_θ(φ(x), u) — a black-box continuous-time residual.
- ``mlp``: Δx = h_θ(φ(x), u) — a discrete-time residual on the next state (Nagabandi et al. 2018).
- ``icode-time``: ICODE whose f and g also see the episode time t — *not* the paper's ICODE, which
  is autonomous; a separate kind that measures how much of δ(t) a time input recovers.

A kind is a :class:`Residual` subclass in its own module, registered with
``@register_residual`` and described by its class attributes (``kind``, ``summary``, ``discrete``,
``uses_time``, ``Options``); everything else — the trainer, the predictive model, the controller
registry, the command line — reads those.
"""

from controllers.residuals.base import (
    ACTIVATIONS,
    FEATURES,
    RESIDUALS,
    Ensemble,
    Residual,
    ResidualConfig,
    ResidualOptions,
    make_residual,
    register_residual,
)
from controllers.residuals.blackbox import MLPResidual, NODEResidual
from controllers.residuals.icode import ICODE, ICODEOptions, TimeICODE

__all__ = [
    "ACTIVATIONS",
    "FEATURES",
    "ICODE",
    "RESIDUALS",
    "Ensemble",
    "ICODEOptions",
    "MLPResidual",
    "NODEResidual",
    "Residual",
    "ResidualConfig",
    "ResidualOptions",
    "TimeICODE",
    "make_residual",
    "register_residual",
]
