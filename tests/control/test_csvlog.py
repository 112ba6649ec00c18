"""CsvLog (issue 15): rows buffered, flushed on a time basis, the same bytes as DictWriter."""

from __future__ import annotations

import csv
import io

from sandbox.control.loop import CsvLog, _fmt


class _Counting(io.StringIO):
    def __init__(self):
        super().__init__()
        self.flushes = 0

    def flush(self):
        self.flushes += 1
        super().flush()


def test_flushes_at_most_flush_s_apart_and_on_request():
    now = [0.0]
    fh = _Counting()
    log = CsvLog(fh, flush_s=1.0, clock=lambda: now[0])
    log({"t_s": 0.0, "x": 1.5})
    assert fh.flushes == 1  # the header and first row go out at once
    for k in range(1, 10):
        now[0] = 0.1 * k
        log({"t_s": now[0], "x": 1.5})
    assert fh.flushes == 1  # 0.9 s: still buffered
    now[0] = 1.0
    log({"t_s": 1.0, "x": 2.0})
    assert fh.flushes == 2
    log.flush()
    assert fh.flushes == 3


def test_same_bytes_as_dictwriter():
    rows = [
        {"t_s": 0.0, "x": float("nan"), "ok": True, "reason": "current_limit", "ev": "a;b"},
        {"t_s": 1 / 3, "x": float("inf"), "ok": False, "reason": "", "ev": "", "extra": 1},
        {"t_s": 2.0, "ok": True},  # missing columns: empty cells
    ]
    a = io.StringIO()
    log = CsvLog(a)
    for r in rows:
        log(r)
    b = io.StringIO()
    w = csv.DictWriter(b, fieldnames=list(rows[0]), extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: _fmt(v) for k, v in r.items()})
    assert a.getvalue() == b.getvalue()
