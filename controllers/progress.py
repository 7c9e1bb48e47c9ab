"""The epochs' progress on stderr while :class:`controllers.trainer.Trainer` fits."""

from __future__ import annotations

import sys
import time


class Progress:
    """The epochs' progress on stderr (with ``on``): a bar on a terminal, else a line every 25 epochs."""

    def __init__(self, on: bool, epochs: int):
        self.on, self.epochs, self.start, self.bar = on, epochs, time.perf_counter(), None
        if on and sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(
                total=epochs, desc="  epochs", unit="epoch", leave=False, file=sys.stderr, dynamic_ncols=True
            )

    def epoch(self, epoch: int, train: float, val: float) -> None:
        if self.bar is not None:
            self.bar.set_postfix_str(f"train {train:.4f} val {val:.4f}")
            self.bar.update(1)
        elif self.on and (epoch + 1) % 25 == 0:
            print(
                f"  epoch {epoch + 1:3d}/{self.epochs}  train {train:.4f}  val {val:.4f}  "
                f"({time.perf_counter() - self.start:.0f} s)",
                file=sys.stderr,
                flush=True,
            )

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
