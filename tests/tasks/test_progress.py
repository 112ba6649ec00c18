"""The run's progress bar (sandbox.tasks.progress.ProgressBar); the sweep's is in
tests/sweep/test_sweep_run.py."""

import io

from sandbox.tasks.progress import ProgressBar


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_run_bar_waits_a_second_then_shows_fraction_and_eta():
    t = iter([0.0, 0.5, 2.0, 2.05, 4.0])
    s = _Tty()
    bar = ProgressBar("setup1", stream=s, clock=lambda: next(t))
    bar(0.1)  # 0.5 s: not yet
    assert s.getvalue() == ""
    bar(0.5)  # 2 s: half done in 2 s, 2 s left
    bar(0.6)  # 0.05 s later: too soon
    bar(1.0)  # the end is always shown
    bar.close()
    text = s.getvalue()
    assert text == (f"\rsetup1 [{'#' * 15}{'.' * 15}]  50.0% eta   2.0 s"
                    f"\rsetup1 [{'#' * 30}] 100.0% eta   0.0 s\n")


def test_run_bar_off_a_terminal_or_quiet_writes_nothing():
    for stream, enabled in ((io.StringIO(), True), (_Tty(), False)):
        bar = ProgressBar("setup1", stream=stream, enabled=enabled, clock=lambda: 10.0)
        bar(1.0)
        bar.close()
        assert stream.getvalue() == ""
