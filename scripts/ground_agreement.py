"""How far the ground a car measures is from the ground its known map gives, along a study's laps.

Every MuJoCo-car episode logs four numbers per state (``extra_ground``: the measured grade and
bank, then the map's at the state's pose; :meth:`mjx_vehicle.plants.base.Plant.logged_ground`). For each
path this prints, over the episodes of one controller, the correlation and the RMS difference
of the two grades and of the two banks — what ``residual.terrain = hold`` and ``map`` differ by.

    python scripts/ground_agreement.py runs/car-inputs-hold --controller mppi
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np


def agreement(study: Path, controller: str) -> dict[str, dict[str, tuple[float, float, int]]]:
    """Path → {"grade", "bank"} → (correlation, RMS difference, states) over ``controller``'s
    episodes (``PLANT_PATH_CONTROLLER_sN.npz``) in ``study/episodes``."""
    logs = defaultdict(list)
    for f in sorted((study / "episodes").glob(f"*_{controller}_s*.npz")):
        with np.load(f) as log:
            if "extra_ground" in log.files:
                path = f.name.split("@", 1)[-1].split("_", 1)[1].rsplit(f"_{controller}_", 1)[0]
                logs[path].append(log["extra_ground"])
    out = {}
    for path, parts in logs.items():
        g = np.concatenate(parts)
        out[path] = {
            name: (
                float(np.corrcoef(g[:, i], g[:, i + 2])[0, 1]),
                float(np.sqrt(np.mean((g[:, i] - g[:, i + 2]) ** 2))),
                len(g),
            )
            for i, name in enumerate(("grade", "bank"))
        }
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("study", type=Path, help="a study directory with MuJoCo-car episodes")
    parser.add_argument("--controller", default="mppi", help="whose episodes (default: nominal MPPI)")
    args = parser.parse_args(argv)
    found = agreement(args.study, args.controller)
    if not found:
        print(f"ground_agreement: no {args.controller} episodes with a logged ground in {args.study}", file=sys.stderr)
        return 2
    print("| Path | States | Grade r | Grade RMS diff | Bank r | Bank RMS diff |")
    print("|---|---|---|---|---|---|")
    for path, m in sorted(found.items()):
        (gr, gd, n), (br, bd, _) = m["grade"], m["bank"]
        print(f"| {path} | {n} | {gr:.2f} | {gd:.3f} | {br:.2f} | {bd:.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
