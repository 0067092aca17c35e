"""The progress bar: tqdm's, with the time left, on a terminal only; messages are lines anywhere;
``--quiet`` writes nothing."""

from __future__ import annotations

import io
import re

from mr_strut_model.workbench.progress import Progress


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def _run(stream: io.StringIO, quiet: bool = False) -> str:
    with Progress("refine 3 parameters", total=40, stream=stream, quiet=quiet) as bar:
        bar("fitting the baseline")
        for k in range(12):
            bar.update(1, note=f"cost {k}")
        bar("refit +minor_loss")
        bar.set_total(48)
    return stream.getvalue()


def test_on_a_terminal_the_bar_counts_and_gives_the_time_left():
    out = _run(_Terminal())
    last = out.replace("\n", "\r").split("\r")
    drawn = [ln for ln in last if ln.startswith("refine 3 parameters")]
    assert drawn, out
    assert re.search(r"12/48 \[\d\d:\d\d<\d\d:\d\d", drawn[-1]), drawn[-1]  # done/total [elapsed<left
    assert "cost 11" in drawn[-1]
    # each message is a whole line of its own, the bar cleared before it
    lines = out.split("\n")
    assert any(ln.endswith("fitting the baseline") for ln in lines) and any(ln.endswith("refit +minor_loss")
                                                                            for ln in lines)


def test_in_a_log_only_the_messages_are_written():
    assert _run(io.StringIO()) == "fitting the baseline\nrefit +minor_loss\n"


def test_quiet_writes_nothing():
    assert _run(_Terminal(), quiet=True) == ""
