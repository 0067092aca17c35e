"""A minimal stderr progress bar for long fits (off with ``--quiet`` or when stderr is no terminal)."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """``with Progress("refine", total=40) as bar: bar.update(); bar.note("cost 1.2")``.

    Draws ``label [#####.....] 12/40 3.1 s  note`` on one stderr line, redrawn at most 10 times a
    second; nothing at all when disabled, so output piped to a file stays clean.
    """

    def __init__(self, label: str, total: int | None = None, enabled: bool = True, stream: TextIO | None = None,
                 width: int = 28):
        self.stream = stream if stream is not None else sys.stderr
        isatty = getattr(self.stream, "isatty", None)
        self.enabled = bool(enabled) and bool(isatty and isatty())
        self.label = label
        self.total = total
        self.count = 0
        self.width = width
        self.text = ""
        self.t0 = time.perf_counter()
        self._last_draw = 0.0

    def __enter__(self) -> "Progress":
        self._draw(force=True)
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def update(self, n: int = 1, note: str | None = None) -> None:
        self.count += n
        if note is not None:
            self.text = note
        self._draw()

    def note(self, text: str) -> None:
        self.text = text
        self._draw()

    def set_total(self, total: int) -> None:
        self.total = total
        self._draw()

    def _draw(self, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if not force and now - self._last_draw < 0.1:
            return
        self._last_draw = now
        el = now - self.t0
        if self.total:
            frac = min(1.0, self.count / self.total)
            fill = int(round(frac * self.width))
            bar = f"[{'#' * fill}{'.' * (self.width - fill)}] {self.count}/{self.total}"
        else:
            bar = f"{self.count}"
        line = f"\r{self.label} {bar} {el:5.1f} s  {self.text}"[:160]
        self.stream.write(line + "\x1b[K")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self._draw(force=True)
            self.stream.write("\n")
            self.stream.flush()
            self.enabled = False
