"""The workbench's progress output: a bar with the time left for long fits, and line messages, on
stderr by default, nothing at all under ``--quiet``.  The bar is tqdm's (drawn only on a
terminal); the messages are plain lines on a terminal or not, so that a log or CI keeps the steps."""

from __future__ import annotations

import sys
from typing import TextIO

from tqdm import tqdm


class Progress:
    """Progress of a long job, in two forms that can share one stream:

    * a bar: ``with Progress("refine", total=40) as bar: bar.update(); bar.note("cost 1.2")`` draws
      ``label  30%|###       | 12/40 [00:03<00:07, 3.9/s, cost 1.2]`` (done, elapsed, time left,
      rate, note), redrawn at most 10 times a second, and only when the stream is a terminal (a
      bar's carriage returns would clutter a log file);
    * messages: ``progress("fitting the baseline")`` writes the text as a line of its own, on a terminal
      or not (a log keeps the steps of a diagnosis); a bar being drawn is cleared first and redrawn after.
      An instance is therefore the ``progress(text)`` callable that ``diagnose`` and ``lm_fit`` take.

    ``quiet=True`` (``--quiet``) writes nothing at all, so output piped to a file stays clean.
    ``stream`` defaults to ``sys.stderr`` as it is when something is written.
    """

    def __init__(self, label: str = "", total: int | None = None, quiet: bool = False, stream: TextIO | None = None):
        self._stream = stream
        self.quiet = bool(quiet)
        isatty = getattr(self.stream, "isatty", None)
        self.enabled = not self.quiet and bool(isatty and isatty())  # the bar is drawn
        self.label = label
        self.total = total
        self.count = 0
        self.text = ""
        self._bar: tqdm | None = None

    @property
    def stream(self) -> TextIO:
        return self._stream if self._stream is not None else sys.stderr

    def _get_bar(self) -> tqdm | None:
        if self.enabled and self._bar is None:
            self._bar = tqdm(total=self.total, desc=self.label, file=self.stream, mininterval=0.1, leave=True,
                             initial=self.count, unit="sim")
            if self.text:
                self._bar.set_postfix_str(self.text, refresh=False)
        return self._bar

    def __enter__(self) -> "Progress":
        bar = self._get_bar()
        if bar is not None:
            bar.refresh()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __call__(self, text: str) -> None:
        """Write ``text`` as a line of its own (nothing when quiet)."""
        if self.quiet:
            return
        if self._bar is not None:
            self._bar.write(text, file=self.stream)  # clears the bar, writes the line, redraws the bar
            self.stream.flush()
        else:
            print(text, file=self.stream, flush=True)

    def update(self, n: int = 1, note: str | None = None) -> None:
        self.count += n
        if note is not None:
            self.text = note
        bar = self._get_bar()
        if bar is not None:
            if note is not None:
                bar.set_postfix_str(note, refresh=False)
            bar.update(n)

    def note(self, text: str) -> None:
        self.text = text
        bar = self._get_bar()
        if bar is not None:
            bar.set_postfix_str(text)

    def set_total(self, total: int) -> None:
        self.total = total
        bar = self._get_bar()
        if bar is not None:
            bar.total = total
            bar.refresh()

    def close(self) -> None:
        """End the bar's line (messages can still be written afterwards)."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        self.enabled = False


__all__ = ["Progress"]
