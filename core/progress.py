"""A dependency-free progress bar for long CLI work (shown only on a terminal)."""

from __future__ import annotations

import sys
import time
from typing import Iterable, Iterator, Optional, TypeVar

T = TypeVar("T")


class Progress:
    """Counts work done; draws ``desc [#####.....] 12/40 3.1s`` on stderr when it is a TTY."""

    def __init__(self, total: int, desc: str = "", stream=None, enabled: Optional[bool] = None):
        self.total = max(int(total), 0)
        self.desc = desc
        self.done = 0
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self._t0 = time.monotonic()
        self._last = 0.0

    def advance(self, n: int = 1) -> None:
        self.done += n
        now = time.monotonic()
        if self.enabled and (now - self._last > 0.1 or self.done >= self.total):
            self._last = now
            width = 30
            frac = self.done / self.total if self.total else 1.0
            bar = "#" * int(frac * width) + "." * (width - int(frac * width))
            self.stream.write(f"\r{self.desc} [{bar}] {self.done}/{self.total} {now - self._t0:.1f}s")
            if self.done >= self.total:
                self.stream.write("\n")
            self.stream.flush()

    def close(self) -> None:
        if self.enabled and self.done < self.total:
            self.stream.write("\n")
            self.stream.flush()


def progress(items: Iterable[T], total: Optional[int] = None, desc: str = "") -> Iterator[T]:
    items = list(items) if total is None else items
    bar = Progress(len(items) if total is None else total, desc)  # type: ignore[arg-type]
    try:
        for it in items:
            yield it
            bar.advance()
    finally:
        bar.close()
