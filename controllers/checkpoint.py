"""Checkpoints of trained residuals: one ``model.pt`` holding a JSON header (format, the residual's
kind and options, the plant, dt and wheelbase it was trained with, the code version) and the state
dict; read back with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import warnings
from pathlib import Path as FilePath

import torch

from controllers.residuals import RESIDUALS, Residual, make_residual
from mjx_vehicle import __version__
from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.errors import UsageError
from mjx_vehicle.io import atomic_path

CHECKPOINT_FORMAT = 2  # 2: the gate β; a format-1 checkpoint must be retrained


def save_checkpoint(file: str | FilePath, residual: Residual, vehicle: VehicleParams, plant: str, extra: dict) -> None:
    header = {
        "format": CHECKPOINT_FORMAT,
        **residual.header(),
        "plant": plant,
        "dt": vehicle.dt,
        "wheelbase": vehicle.wheelbase,
        "code_version": __version__,
        **extra,
    }
    with atomic_path(file) as tmp:
        torch.save({"header": json.dumps(header), "state_dict": residual.state_dict()}, tmp)


def _read(file: FilePath) -> tuple[dict, dict]:
    """``(header, state_dict)`` of a checkpoint file, or of the ``model.pt`` in a folder that
    ``train`` wrote; one that is not ours raises UsageError."""
    if file.is_dir() and (file / "model.pt").is_file():
        file = file / "model.pt"
    if not file.is_file():
        hint = " (no model.pt in that folder)" if file.is_dir() else ""
        raise UsageError(f"checkpoint not found: {file}{hint}")
    try:
        with warnings.catch_warnings():  # torch's own (a damaged pickle header) would be a second line
            warnings.simplefilter("ignore")
            blob = torch.load(file, map_location="cpu", weights_only=True)
        header = json.loads(blob["header"])
        state = blob["state_dict"]
        if not isinstance(header, dict) or not isinstance(state, dict):
            raise TypeError("header or state_dict of the wrong type")
    except Exception:  # a CSV, a JSON file, a foreign torch file: the reason is that it is not ours
        raise UsageError(
            f"cannot read checkpoint {file}: it is not an mjx-vehicle checkpoint (the model.pt that `train` writes)"
        ) from None
    return header, state


def checkpoint_header(file: str | FilePath) -> dict:
    """The header of a checkpoint (its kind, options, plant, dt, wheelbase, …), without building
    the residual; a file that is not a checkpoint raises UsageError."""
    return _read(FilePath(file))[0]


def load_checkpoint(file: str | FilePath, vehicle: VehicleParams | None = None, kind: str | None = None):
    """``(residual, header)`` from a checkpoint; a corrupt or mismatched one raises UsageError."""
    file = FilePath(file)
    header, state = _read(file)
    if header.get("format") != CHECKPOINT_FORMAT:
        raise UsageError(
            f"checkpoint {file} has format {header.get('format')!r}, expected {CHECKPOINT_FORMAT} "
            "(retrain it with this version's `train`)"
        )
    if kind is not None and header.get("kind") != kind:
        raise UsageError(f"checkpoint {file} holds a {header.get('kind')!r} residual; this controller needs {kind!r}")
    if vehicle is not None:
        for key in ("dt", "wheelbase"):
            try:
                trained = float(header.get(key))
            except (TypeError, ValueError, OverflowError):  # missing, a list, a word: no number
                trained = math.nan
            if not abs(trained - getattr(vehicle, key)) <= 1e-12:  # NaN too is a mismatch
                raise UsageError(
                    f"checkpoint {file} was trained with vehicle.{key}={header.get(key)}, "
                    f"config has {getattr(vehicle, key)}"
                )
    try:
        cls = RESIDUALS.get(header["kind"])
        known = {f.name for f in dataclasses.fields(cls.Options)}
        options = cls.Options(**{k: tuple(v) if isinstance(v, list) else v for k, v in header.items() if k in known})
        residual = make_residual(header["kind"], options)
        for key, value in residual.state_dict().items():  # written before the acceptances against dob-mppi: 1
            if key.endswith(("observer_scale", "adapt_scale")):
                state.setdefault(key, value)
        residual.load_state_dict(state)
    except UsageError:  # the options' own checks name the key
        raise
    except (KeyError, RuntimeError, TypeError, ValueError, OverflowError) as exc:  # 10**400 for a float
        raise UsageError(f"checkpoint {file} does not match its header: {' '.join(str(exc).split())[:200]}") from None
    residual.eval()
    return residual, header
