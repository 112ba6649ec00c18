"""A short Setup-1 protocol (a 4 mm move on schedule, then a 0.5 s hold) that several protocol
tests run."""

SHORT = """name = "short"
setup = 1

[[marbles]]
id = "fm"
kind = "ferrofluid"
x_m = 0.0

[[steps]]
do = "move"
marble = "fm"
to_m = 0.004
speed_m_s = 0.004
on_schedule = true

[[steps]]
do = "hold"
duration_s = 0.5
"""
