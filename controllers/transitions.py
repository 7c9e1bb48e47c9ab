"""Transitions (x_t, u_t, x_{t+1}) and the replay buffer D = D_rand ∪ D_task they make up."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path as FilePath

import numpy as np

RANDOM, TASK = 0, 1  # transition sources
TRAINING_SEEDS = 1_000_000  # `train` seeds its episodes and phases from here on; evaluation seeds stay below
HELD_OUT = 20_000  # a saved dataset's task laps with episode ids from here on were held out (never trained on)


@dataclass
class Transitions:
    """N transitions. ``episode`` and ``step`` locate each one, so k-step windows can be cut.

    Attributes:
        x, x_next: ``[N, 5]``; u: ``[N, 2]``; t: ``[N]`` time of x (s);
        source: ``[N]`` RANDOM or TASK; episode: ``[N]`` episode index; step: ``[N]`` step in it;
        ground: ``[N, 4]`` the grade and bank the plant measured at x and those of its map there
            (:mod:`controllers.ground`; zeros where it has none, and in a dataset saved before they
            were logged).
    """

    x: np.ndarray
    u: np.ndarray
    x_next: np.ndarray
    t: np.ndarray
    source: np.ndarray
    episode: np.ndarray
    step: np.ndarray
    ground: np.ndarray | None = None

    def __post_init__(self):
        if self.ground is None:
            self.ground = np.zeros((len(self.x), 4))

    def __len__(self) -> int:
        return len(self.x)

    @classmethod
    def from_trajectory(cls, states, controls, times, source: int, episode: int, ground=None) -> Transitions:
        """The transitions of one episode: ``states [N+1, 5]``, ``controls [N, 2]``, ``times [N+1]``
        (and ``ground [N+1, 4]``, the plant's logged ground at the states, when it logs it)."""
        n = len(controls)
        return cls(
            np.asarray(states[:n], float),
            np.asarray(controls, float),
            np.asarray(states[1 : n + 1], float),
            np.asarray(times[:n], float),
            np.full(n, source),
            np.full(n, episode),
            np.arange(n),
            None if ground is None else np.asarray(ground[:n], float).reshape(n, 4),
        )

    @classmethod
    def concat(cls, parts: list[Transitions]) -> Transitions:
        return cls(*(np.concatenate([getattr(p, k) for p in parts]) for k in cls.__dataclass_fields__))

    def select(self, mask: np.ndarray) -> Transitions:
        return Transitions(*(getattr(self, k)[mask] for k in self.__dataclass_fields__))

    def save(self, file: str | FilePath, meta: dict) -> None:
        np.savez(file, **{k: getattr(self, k) for k in self.__dataclass_fields__}, meta=np.array(json.dumps(meta)))

    @classmethod
    def load(cls, file: str | FilePath) -> tuple[Transitions, dict]:
        with np.load(file, allow_pickle=False) as d:
            return cls(*(d[k] for k in cls.__dataclass_fields__ if k in d.files)), json.loads(str(d["meta"]))


@dataclass
class Branches:
    """B open-loop branches of the plant off logged laps: branch b starts at row ``row[b]`` of the
    laps' :class:`Transitions` (its state and time) and is driven by controls ``u[b]`` that do not
    depend on that lap's realisation, reaching the plant's states ``truth[b]``.

    Attributes:
        row: ``[B]`` start rows; u: ``[B, H, 2]`` controls; truth: ``[B, H, 5]`` the plant's states
            after each of them.
    """

    row: np.ndarray
    u: np.ndarray
    truth: np.ndarray

    def __len__(self) -> int:
        return len(self.row)

    @classmethod
    def concat(cls, parts: list[Branches], offsets: list[int]) -> Branches:
        """The branches of laps concatenated in this order, each part's rows moved by its lap's offset."""
        rows = [p.row + o for p, o in zip(parts, offsets, strict=True)]
        return cls(np.concatenate(rows), *(np.concatenate([getattr(p, k) for p in parts]) for k in ("u", "truth")))
