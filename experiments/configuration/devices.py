"""Which torch device the rollouts run on: ``mppi.device`` checked against this machine."""

from __future__ import annotations

import dataclasses

from mjx_vehicle.errors import UsageError


def check_device(device: str) -> None:
    """``mppi.device`` must be a torch device that this machine has: an unknown or absent one is
    bad input, refused before anything runs (not a failure in the first rollout)."""
    import torch

    try:
        kind = torch.device(device)
    except (RuntimeError, ValueError, TypeError):
        raise UsageError(f"mppi.device must be cpu, cuda or cuda:N, got {device!r}") from None
    if kind.type == "cpu":
        return
    if kind.type != "cuda":
        raise UsageError(f"mppi.device must be cpu, cuda or cuda:N, got {device!r}")
    if not torch.cuda.is_available() or (kind.index is not None and kind.index >= torch.cuda.device_count()):
        raise UsageError(f"mppi.device {device!r}: torch {torch.__version__} sees no such CUDA device here")


def with_device(cfg, device: str):
    """``cfg`` (an :class:`~experiments.configuration.config.Config`) with its rollouts on ``device``; a clear
    error when CUDA is asked for and absent."""
    import torch

    if device != "cpu" and not torch.cuda.is_available():
        raise UsageError(f"--device {device}: torch {torch.__version__} sees no CUDA device here")
    return dataclasses.replace(cfg, mppi=dataclasses.replace(cfg.mppi, device=device))
