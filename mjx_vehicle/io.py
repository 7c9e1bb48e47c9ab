"""Files written all-or-nothing, and JSON that strict readers accept.

Every result file of the project goes through :func:`atomic_path` (or its two shorthands): the
data is written to a hidden sibling and moved into place with one ``os.replace``, so a reader
(or a resumed study) sees either the whole file or none of it — never half of it.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np


@contextmanager
def atomic_path(file: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``file`` with the same suffix (``np.savez`` and ffmpeg look at
    it); when the block ends normally it replaces ``file``, otherwise it is removed."""
    file = Path(file)
    tmp = file.with_name(f".{file.stem}.tmp-{os.getpid()}{file.suffix}")
    try:
        yield tmp
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, file)


def atomic_write_text(file: str | Path, text: str) -> None:
    with atomic_path(file) as tmp:
        tmp.write_text(text)


@contextmanager
def atomic_dir(out: str | Path) -> Iterator[Path]:
    """Yield a temporary sibling directory; on success it becomes ``out`` (which must be absent or
    empty), on error it vanishes."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if out.exists():
        out.rmdir()
    os.replace(tmp, out)


def json_dumps(data) -> str:
    """JSON with NaN/inf written as null (strict JSON has no NaN), numpy scalars as Python numbers."""

    def clean(value):
        if isinstance(value, float) and not math.isfinite(value):
            return None
        if isinstance(value, dict):
            return {k: clean(v) for k, v in value.items()}
        if isinstance(value, list | tuple):
            return [clean(v) for v in value]
        if isinstance(value, np.generic):
            return clean(value.item())
        return value

    return json.dumps(clean(data), indent=2) + "\n"


def numerics() -> dict[str, str]:
    """The libraries and the CPU kernels that a run's floating-point rounding depends on:
    the same config and seed give the same model on one machine and environment, and another
    model where these differ (README, "Determinism"). Recorded in every ``training.json``."""
    import platform
    from importlib.metadata import PackageNotFoundError, version

    import torch

    found = {"python": platform.python_version(), "machine": platform.machine()}
    for package in ("torch", "numpy", "scipy", "mujoco", "scikit-learn"):
        try:
            found[package] = version(package)
        except PackageNotFoundError:
            found[package] = "absent"
    found["torch_cpu_capability"] = torch.backends.cpu.get_cpu_capability()
    try:  # numpy's own dispatch (its sin, exp, … differ in the last bits between these)
        from numpy._core._multiarray_umath import __cpu_features__ as features

        found["numpy_simd"] = " ".join(f for f in ("AVX2", "AVX512F", "AVX512_SKX") if features.get(f)) or "none"
    except ImportError:
        found["numpy_simd"] = "unknown"
    return found
