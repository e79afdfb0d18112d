"""`cosim analyze`'s progress line: silent for 2 s, then alive even through one long step."""

import io
import time

from cosim.analysis import Progress


def test_a_long_step_keeps_the_line_alive_and_close_clears_it():
    out = io.StringIO()
    progress = Progress(out, after=0.2, tick=0.05)
    progress("building the learner")       # one step that outlasts the silent start by itself
    time.sleep(0.6)
    progress.close()
    text = out.getvalue()
    assert text.count("\rcosim analyze: building the learner (") >= 3, text
    assert text.endswith("\r\033[K")
    size = len(text)
    time.sleep(0.15)
    assert len(out.getvalue()) == size        # the ticking thread has stopped


def test_a_short_analysis_prints_nothing():
    out = io.StringIO()
    progress = Progress(out)
    progress("the trial with u = 0")
    progress.close()
    assert out.getvalue() == ""
