"""What the config asks of this machine: ``mppi.device`` and ``threads`` checked against it."""

from __future__ import annotations

import dataclasses
import functools
import os
import sys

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


@functools.cache  # once per process and value: a study resolves the config once per plant
def check_threads(threads: int) -> None:
    """``threads`` above this machine's core count (``os.cpu_count()``) slows every process it
    runs in (torch's threads then take turns on the cores): one line on stderr, not an error."""
    cores = os.cpu_count()
    if cores is not None and threads > cores:
        print(
            f"mjx-vehicle: warning: threads = {threads} is more than this machine's {cores} cores; "
            "each process will wait for its own threads",
            file=sys.stderr,
        )


def with_device(cfg, device: str):
    """``cfg`` (an :class:`~experiments.configuration.config.Config`) with its rollouts on ``device``; a clear
    error when CUDA is asked for and absent."""
    import torch

    if device != "cpu" and not torch.cuda.is_available():
        raise UsageError(f"--device {device}: torch {torch.__version__} sees no CUDA device here")
    return dataclasses.replace(cfg, mppi=dataclasses.replace(cfg.mppi, device=device))
