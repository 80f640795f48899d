"""One progress display for every long command: a tqdm bar on a terminal, and on anything else
(a log file, CI) a plain line at a steady cadence (``FLEETBENCH_PROGRESS_EVERY`` seconds, default
30), each with the rate and an ETA."""

from __future__ import annotations

import math
import os
import sys
import time


def _fmt_s(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


class Progress:
    """``update(n, **postfix)`` sets the position to ``n`` of ``total``; ``close()`` ends it."""

    def __init__(self, label: str, total: float, initial: float = 0, unit: str = "step", enabled: bool = True,
                 stream=None, every_s: float | None = None):
        self.stream = stream or sys.stderr
        self.label, self.total, self.unit = label, total, unit
        self.enabled = enabled
        tty = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.bar = None
        if tty:
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=initial, desc=label, unit=unit, unit_scale=True, file=self.stream,
                            dynamic_ncols=True, leave=True)
        self.every = every_s if every_s is not None else float(os.environ.get("FLEETBENCH_PROGRESS_EVERY", "30"))
        self.t0, self.start, self.n = time.perf_counter(), initial, initial
        self.last = self.t0

    def update(self, n: float, **postfix) -> None:
        self.n = n
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.n = n
            if postfix:
                self.bar.set_postfix({k: (f"{v:.3g}" if isinstance(v, float) else v) for k, v in postfix.items()},
                                     refresh=False)
            self.bar.refresh()
            return
        now = time.perf_counter()
        if now - self.last >= self.every:
            self.last = now
            self._line(postfix)

    def _line(self, postfix: dict) -> None:
        el = time.perf_counter() - self.t0
        rate = (self.n - self.start) / el if el > 0 else 0.0
        eta = (self.total - self.n) / rate if rate > 0 else float("inf")
        extra = "".join(f"  {k} {v:.3g}" if isinstance(v, float) else f"  {k} {v}" for k, v in postfix.items())
        pct = 100 * self.n / self.total if self.total else 100.0
        per = f"{rate:,.1f} {self.unit}s/s" if rate >= 0.1 or rate == 0 else f"{3600 * rate:,.1f} {self.unit}s/h"  # slow units: per hour
        # a fractional position (the matrix counts its runs in flight by their share done) keeps its
        # decimal: "9/82 runs" with 7 finished read as 9 finished
        n = f"{self.n:,.1f}" if self.n != int(self.n) else f"{self.n:,.0f}"
        print(f"[{self.label}] {n}/{self.total:,.0f} {self.unit}s ({pct:.0f}%)  {per}  "
              f"elapsed {_fmt_s(el)}  ETA {_fmt_s(eta)}{extra}", file=self.stream, flush=True)

    def close(self, finished: bool = False, **postfix) -> None:
        """``finished``: the work ended where it stands (an episode that ends before the horizon):
        the last line says 100%, not an ETA for steps that will never run."""
        if finished:
            self.total = self.n
            if self.bar is not None:
                self.bar.total = self.n
        if not self.enabled:
            return
        if self.bar is not None:
            if postfix:
                self.bar.set_postfix({k: (f"{v:.3g}" if isinstance(v, float) else v) for k, v in postfix.items()})
            self.bar.close()
        else:
            self._line(postfix)
