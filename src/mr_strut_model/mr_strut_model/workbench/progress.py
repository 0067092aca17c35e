"""The workbench's progress output: a one-line bar for long fits and line messages, on stderr by default,
nothing at all under ``--quiet``."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """Progress of a long job, in two forms that can share one stream:

    * a bar: ``with Progress("refine", total=40) as bar: bar.update(); bar.note("cost 1.2")`` draws
      ``label [#####.....] 12/40 3.1 s  note`` on one line, redrawn at most 10 times a second, and only
      when the stream is a terminal (a bar's carriage returns would clutter a log file);
    * messages: ``progress("fitting the baseline")`` writes the text as a line of its own, on a terminal
      or not (a log keeps the steps of a diagnosis); a bar being drawn is cleared first and redrawn after.
      An instance is therefore the ``progress(text)`` callable that ``diagnose`` and ``lm_fit`` take.

    ``quiet=True`` (``--quiet``) writes nothing at all, so output piped to a file stays clean.
    ``stream`` defaults to ``sys.stderr`` as it is when something is written.
    """

    def __init__(self, label: str = "", total: int | None = None, quiet: bool = False, stream: TextIO | None = None,
                 width: int = 28):
        self._stream = stream
        self.quiet = bool(quiet)
        isatty = getattr(self.stream, "isatty", None)
        self.enabled = not self.quiet and bool(isatty and isatty())  # the bar is drawn
        self.label = label
        self.total = total
        self.count = 0
        self.width = width
        self.text = ""
        self.t0 = time.perf_counter()
        self._last_draw = 0.0
        self._drawn = False  # a bar is on the current line

    @property
    def stream(self) -> TextIO:
        return self._stream if self._stream is not None else sys.stderr

    def __enter__(self) -> "Progress":
        self._draw(force=True)
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __call__(self, text: str) -> None:
        """Write ``text`` as a line of its own (nothing when quiet)."""
        if self.quiet:
            return
        if self._drawn:
            self.stream.write("\r\x1b[K")
        print(text, file=self.stream, flush=True)
        if self._drawn:
            self._draw(force=True)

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
        self._drawn = True

    def close(self) -> None:
        """End the bar's line (messages can still be written afterwards)."""
        if self.enabled:
            self._draw(force=True)
            self.stream.write("\n")
            self.stream.flush()
            self.enabled = False
            self._drawn = False
