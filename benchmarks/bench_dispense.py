"""``python -m benchmarks.bench_dispense [--seeds 10] [--preset default,rig] [--out DIR]``.

Issue 27 item 4 over seeds and plants: one ``carry`` run per seed and plant (the default plant,
and ``--preset rig``), and per run the figures of a dispense that stays dispensed: detaches
after the dispense command, a re-attach within ``task.settle_s``, the liquid marble's end
surface gap to the FM (mm and capillary lengths), its end speed and its closing speed on the FM
relative to the water, the release speed and the drifts, and ``dispense_held``. Writes
``DIR/dispense.json`` and ``DIR/dispense.md`` (default ``benchmarks/results/``) and prints the
table. Not a timing benchmark: the suite tests a few seeds, this runs all of them.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from sandbox.tasks import get
from sandbox.tasks.runner import resolve_params, run_scenario

KEYS = (
    "n_detach_after_dispense",
    "lm_reattached",
    "lm_end_gap_m",
    "lm_end_gap_lc",
    "lm_end_speed_m_s",
    "lm_end_closing_speed_m_s",
    "lm_release_speed_m_s",
    "lm_drift_after_release_m",
    "lm_drift_from_carried_m",
    "lm_coast_drift_m",
    "dispense_held",
)


def run(seeds: int = 10, presets: tuple[str, ...] = ("default", "rig")) -> list[dict]:
    """One carry run per seed and preset (``"default"``: no preset); the figures per run."""
    mod = get("carry")
    rows = []
    for preset in presets:
        for seed in range(seeds):
            p = resolve_params(mod, seed=seed, preset=None if preset == "default" else preset)
            with tempfile.TemporaryDirectory() as d:
                m = run_scenario(mod, p, Path(d), plots=False, screenshots_s=()).metrics
            rows.append({"preset": preset, "seed": seed, **{k: m[k] for k in KEYS}})
    return rows


def table(rows: list[dict]) -> str:
    """The markdown table of :func:`run`'s rows."""
    head = ("| plant | seed | detaches after the command | re-attached | end gap | end speed "
            "(closing on the FM, rel. water) | release speed | drift from release / carried "
            "(coasting predicts) | held |\n|---|---|---|---|---|---|---|---|---|\n")
    out = []
    for r in rows:
        out.append(
            f"| {r['preset']} | {r['seed']} | {r['n_detach_after_dispense']} | "
            f"{'yes' if r['lm_reattached'] else 'no'} | {r['lm_end_gap_m'] * 1e3:.1f} mm "
            f"({r['lm_end_gap_lc']:.1f} Lc) | {r['lm_end_speed_m_s'] * 1e3:+.2f} mm/s "
            f"({r['lm_end_closing_speed_m_s'] * 1e3:+.2f}) | "
            f"{r['lm_release_speed_m_s'] * 1e3:+.1f} mm/s | "
            f"{r['lm_drift_after_release_m'] * 1e3:.1f} / {r['lm_drift_from_carried_m'] * 1e3:.1f}"
            f" mm ({r['lm_coast_drift_m'] * 1e3:.1f}) | "
            f"{'**yes**' if r['dispense_held'] else 'no'} |"
        )
    held: dict[str, list[bool]] = {}
    for r in rows:
        held.setdefault(r["preset"], []).append(r["dispense_held"])
    tail = "\n".join(f"{k}: dispense_held {sum(v)} of {len(v)}" for k, v in held.items())
    return head + "\n".join(out) + "\n\n" + tail + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_dispense")
    ap.add_argument("--seeds", type=int, default=10, help="seeds 0..N-1 (default 10)")
    ap.add_argument("--preset", default="default,rig", help="comma list; 'default': no preset")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
    a = ap.parse_args(argv)
    if a.seeds < 1:
        ap.error("--seeds: a count of seeds, at least 1")
    rows = run(a.seeds, tuple(s.strip() for s in a.preset.split(",") if s.strip()))
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "dispense.json").write_text(json.dumps(rows, indent=1))
    md = table(rows)
    (a.out / "dispense.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
