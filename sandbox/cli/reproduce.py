"""``sandbox reproduce``: rerun the paper's claims and regenerate ``docs/reproduction.md``.

One command turns seeded runs into the document, so its figures cannot drift from the runs:

    sandbox reproduce --out runs/reproduce            # every section (a few minutes)
    sandbox reproduce --out DIR --only scenarios      # rerun some sections, keep the others

It writes ``DIR/reproduction.json`` (the figures), ``DIR/reproduction.md`` and, with
``--write-docs``, ``docs/reproduction.json`` and ``docs/reproduction.md``. The document is a
pure function of the figures (:func:`reproduction_markdown`); the figures come from

* ``scenarios``: every scenario at its defaults, seed 0 (what ``sandbox run NAME`` does);
* ``forcemap``: the zero-force points of Setup 3 and of Setup 1 at 1 A (``sandbox forcemap``);
* ``compare``: Setups 1-3 at the periods 50/25/12.5/6 s, 1 cm amplitude (``sandbox compare``);
* ``robust``: the three Monte Carlo cases of the robustness table (``sandbox robust``).

Tests (``tests/tasks/test_reproduction.py``) check that the committed document is
:func:`reproduction_markdown` of the committed figures, and that seeded runs of the
``scenarios`` and ``forcemap`` sections give the same figures as printed; ``compare`` and
``robust`` are checked through the stored figures only (regenerate them with this command).
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sandbox.errors import ConfigError

SECTIONS = ("scenarios", "forcemap", "compare", "robust")
SCENARIO_NAMES = (
    "setup1", "setup2", "setup3", "two-marbles", "mixing-a", "mixing-b", "carry", "extract",
)
COMPARE_PERIODS_S = (50.0, 25.0, 12.5, 6.0)
COMPARE_AMPLITUDE_M = 0.01
ROBUST_RUNS = 20
ROBUST_UNCERTAIN_A = ("beta=20%", "chi=±10%", "moment=10%", "k=5%")
ROBUST_CASES: dict[str, dict[str, Any]] = {  # ripple force as written on the command line
    "a": {"uncertain": ROBUST_UNCERTAIN_A, "force_std_n": "2e-8"},
    "b": {"uncertain": ("beta=20%",), "force_std_n": "1e-7"},
    "c": {"uncertain": ("beta=20%",), "force_std_n": "3e-7"},
}
DOC = Path(__file__).resolve().parents[2] / "docs" / "reproduction.md"
FIGURES = DOC.with_suffix(".json")


# ------------------------------------------------------------------------------ figures


def scenario_figures(results: dict[str, Any]) -> dict[str, Any]:
    """Figures of the ``scenarios`` section from each scenario's run.

    ``results`` maps a scenario name to its :class:`~sandbox.tasks.runner.RunResult` (metrics
    and log rows of a seeded run at the defaults).
    """
    from sandbox.control.metrics import column

    m = {k: r.metrics for k, r in results.items()}
    f: dict[str, Any] = {}
    for s in ("setup1", "setup2", "setup3"):
        f[f"{s}.mae_mm"] = m[s]["mae_mm"]
        f[f"{s}.max_error_mm"] = m[s]["max_error_mm"]
        f[f"{s}.energy_j"] = m[s]["energy_j"]
        f[f"{s}.sim_s"] = m[s]["sim_s"]
        f[f"{s}.saturated_fraction"] = m[s]["saturated_fraction"]
        for act, rng in m[s]["actuators"].items():
            for k in ("min", "max", "p2", "p98"):
                f[f"{s}.{act}.{k}"] = rng[k]
    tm = m["two-marbles"]
    for i in ("0", "1"):
        f[f"two-marbles.marble{i}.mae_mm"] = tm["marbles"][i]["mae_mm"]
    for act, rng in tm["actuators"].items():
        f[f"two-marbles.{act}.min"], f[f"two-marbles.{act}.max"] = rng["min"], rng["max"]
    f["two-marbles.saturated_fraction"] = tm["saturated_fraction"]
    for s in ("mixing-a", "mixing-b"):
        f[f"{s}.mae_mm"] = m[s]["mae_mm"]
        a = m[s]["actuators"]["coil_current_a"]
        f[f"{s}.coil_current_a.min"], f[f"{s}.coil_current_a.max"] = a["min"], a["max"]
    c = m["carry"]
    for k in ("attached_at_s", "detached_at_s", "nm_mae_mm", "max_error_mm", "sim_s",
              "n_attach", "n_detach", "dispense_at_s", "nm_release_x_m",
              "nm_release_speed_m_s", "nm_drift_mm", "outcome", "lm_drift_after_release_m"):
        f[f"carry.{k}"] = c[k]
    cap = [e["t"] for e in c["events"] if e["kind"] == "captured"]
    f["carry.captured_at_s"] = cap[0] if cap else math.nan
    # the FM's tracking error while it carries: from attachment to the dispense command
    rows = results["carry"].rows
    t, err = column(rows, "t_s"), column(rows, "err0_m")
    sel = (t >= c["attached_at_s"]) & (t < c["dispense_at_s"])
    f["carry.fm_mae_carrying_mm"] = float(np.mean(np.abs(err[sel])) * 1e3)
    f["carry.dispense_s"] = _dispense_s()
    e = m["extract"]
    for k in ("contact_at_s", "penetration_at_s", "needle_full_at_s", "completed_at_s",
              "extracted_fraction", "volume_conservation_rel_error", "needle_capacity_m3"):
        f[f"extract.{k}"] = e[k]
    f["extract.outcome"] = e["outcome"]
    return f


def _dispense_s() -> float:
    from sandbox.tasks import get

    return float(get("carry").default_params().task.dispense_s)


def run_scenarios(out_dir: Path, names: Sequence[str] = SCENARIO_NAMES) -> dict[str, Any]:
    """Seeded runs (seed 0, defaults) of ``names``; the results by name."""
    from sandbox.tasks import get
    from sandbox.tasks.runner import resolve_params, run_scenario

    out = {}
    for name in names:
        mod = get(name)
        params = resolve_params(mod, seed=0)
        out[name] = run_scenario(mod, params, out_dir / name, plots=False, screenshots_s=())
    return out


def forcemap_figures() -> dict[str, Any]:
    """Zero-force points on the axis: Setup 3 at its defaults, Setup 1 at 1 A."""
    from sandbox.cli import setup_force_map
    from sandbox.params import default_params

    p = default_params()
    f: dict[str, Any] = {}
    for setup, current in ((3, None), (1, 1.0)):
        _, fmap = setup_force_map(p, setup, current, None)
        f[f"forcemap.setup{setup}.zeros"] = [[float(x), bool(s)] for x, s in fmap.zeros]
    return f


def compare_figures(out_dir: Path) -> dict[str, Any]:
    """MAE and energy of Setups 1-3 at :data:`COMPARE_PERIODS_S` (``sandbox compare``)."""
    from sandbox.tasks.compare import compare

    table = compare(list(COMPARE_PERIODS_S), out_dir, seed=0, amplitude_m=COMPARE_AMPLITUDE_M)
    f: dict[str, Any] = {}
    for r in table:
        key = f"compare.setup{r['setup']}.T{r['period_s']:g}"
        f[f"{key}.mae_mm"], f[f"{key}.energy_j"] = r["mae_mm"], r["energy_j"]
    return f


def robust_command(case: str) -> str:
    """The ``sandbox robust`` command line of a case of the robustness table."""
    c = ROBUST_CASES[case]
    unc = " ".join(f"--uncertain {u}" for u in c["uncertain"])
    return (f"sandbox robust --setups 1,2,3 {unc} --set disturbance.force_std_n="
            f"{c['force_std_n']} --runs {ROBUST_RUNS} --out runs/robust-{case}")


def robust_figures(out_dir: Path, workers: int | None = None) -> dict[str, Any]:
    """p50 / p95 / mean MAE, lost and captured counts of each robustness case and setup."""
    from sandbox.sweep.executors import make_executor
    from sandbox.sweep.robust import parse_uncertain, robust

    names = ["setup1", "setup2", "setup3"]
    f: dict[str, Any] = {}
    for case, c in ROBUST_CASES.items():
        specs = [parse_uncertain(u) for u in c["uncertain"]]
        with make_executor(workers) as ex:
            res = robust(names, specs, ROBUST_RUNS, out_dir / f"robust-{case}", ex,
                         base={"disturbance.force_std_n": float(c["force_std_n"])}, plot=False)
        for s in res["summary"]:
            key = f"robust.{case}.{s['scenario']}"
            for k in ("mae_mm_p50", "mae_mm_p95", "mae_mm_mean", "lost_fraction", "runs"):
                f[f"{key}.{k}"] = s[k]
            rows = [r for r in res["rows"] if r.get("scenario") == s["scenario"]]
            f[f"{key}.captured"] = sum(1 for r in rows if (r.get("n_captured") or 0) > 0)
    return f


def feasibility_figures() -> dict[str, Any]:
    """The layout's force margins (``docs/parameters.md``), quoted in the prose."""
    from sandbox.docgen import feasibility

    fe = feasibility()
    return {"feasibility.s3_margin": fe["s3_margin"],
            "feasibility.s2_at90_near_n": fe["s2_at90_near_n"]}


# ------------------------------------------------------------------------------ document


def _pm(v: float, fmt: str = ".2f") -> str:
    return f"{v:+{fmt}}" if v != 0 else f"{0:{fmt}}"


def _zeros_text(zeros) -> tuple[str, str]:
    stable = [x for x, s in zeros if s]
    unstable = sorted(abs(x) for x, s in zeros if not s)
    st = ", ".join(f"x = {x * 100:.3f} cm" for x in stable) or "none"
    un = ", ".join(sorted({f"{x * 100:.2f}" for x in unstable}))
    return st, un


def reproduction_markdown(f: dict[str, Any]) -> str:
    """The full text of ``docs/reproduction.md`` from the figures ``f`` (pure formatting)."""

    def g(key: str, fmt: str = ".3f") -> str:
        return f"{f[key]:{fmt}}"

    def rng(prefix: str, lo: str = "min", hi: str = "max", fmt: str = ".2f", signed=True) -> str:
        a, b = f[f"{prefix}.{lo}"], f[f"{prefix}.{hi}"]
        if signed:
            return f"{_pm(a, fmt)} .. {_pm(b, fmt)}"
        return f"{a:{fmt}} .. {b:{fmt}}"

    s3a = [f["setup3.magnet1_angle_deg.min"], f["setup3.magnet2_angle_deg.min"]]
    s3b = [f["setup3.magnet1_angle_deg.max"], f["setup3.magnet2_angle_deg.max"]]
    z3, u3 = _zeros_text(f["forcemap.setup3.zeros"])
    z1 = f["forcemap.setup1.zeros"]
    z1_text = "; ".join(
        f"x = {x * 100:.2f} cm, {'stable' if s else 'unstable'}" for x, s in z1
    )
    n1 = len(z1)
    periods = " / ".join(f"{p:g}" for p in COMPARE_PERIODS_S)

    def cmp(metric: str, fmt: str) -> str:
        return "; ".join(
            f"Setup {s} " + " / ".join(
                f"{f[f'compare.setup{s}.T{p:g}.{metric}']:{fmt}}" for p in COMPARE_PERIODS_S)
            for s in (1, 2, 3)
        )

    tm_sat = f["two-marbles.saturated_fraction"]
    tm_sat_text = "no saturation" if tm_sat == 0 else f"saturated on {tm_sat * 100:.1f} % of ticks"
    s1, s2 = f["setup1.mae_mm"], f["setup2.mae_mm"]
    date = f.get("generated", "")

    rows = [
        ("Setup 1 tracks Eq 15 (Fig 5b)", "MAE 0.47 mm",
         f"MAE {g('setup1.mae_mm')} mm (max {g('setup1.max_error_mm', '.2f')} mm)",
         "`sandbox run setup1`"),
        ("Setup 1 current (Fig 5c)", "about -1 .. +1.2 A",
         f"{rng('setup1.coil_current_a')} A (2nd-98th percentile "
         f"{rng('setup1.coil_current_a', 'p2', 'p98')} A)", "`sandbox run setup1`"),
        ("Setup 2 tracks Eq 15 (Fig 6b)", "MAE 0.94 mm",
         f"MAE {g('setup2.mae_mm')} mm (max {g('setup2.max_error_mm', '.2f')} mm)",
         "`sandbox run setup2`"),
        ("Setup 2 angle (Fig 6c)", "mostly 30 .. 150 deg",
         f"{rng('setup2.magnet1_angle_deg', fmt='.1f', signed=False)} deg (2nd-98th percentile "
         f"{rng('setup2.magnet1_angle_deg', 'p2', 'p98', '.1f', False)} deg)",
         "`sandbox run setup2`"),
        ("Setup 1 more precise than Setup 2", "0.47 < 0.94 mm",
         f"{s1:.3f} {'<' if s1 < s2 else '>='} {s2:.3f} mm", "both above"),
        ("Setup 3 angles (Fig 7c)", "within 0 .. 90 deg",
         f"{min(s3a):.1f} .. {max(s3b):.1f} deg (both magnets); MAE {g('setup3.mae_mm')} mm; "
         f"the map saturates on {f['setup3.saturated_fraction'] * 100:.1f} % of ticks",
         "`sandbox run setup3`"),
        ("Setup 3 has a stable equilibrium (Fig 7d)", "stable point between the magnets",
         f"zero force at {z3}, stable (dF/dx < 0); unstable points at +-{u3} cm "
         "(capture beyond them)", "`sandbox forcemap --setup 3 --out m.csv --png m.png`"),
        ("Setups 1 and 2 have no stable equilibrium", "",
         f"Setup 1 at 1 A: {'one zero' if n1 == 1 else f'{n1} zeros'} at {z1_text} "
         "(the crossover distance r*)", "`sandbox forcemap --setup 1 --out m1.csv`"),
        ("Setup 1 uses less energy than 2 and 3", "qualitative",
         f"{g('setup1.energy_j', '.1f')} J against {g('setup2.energy_j', '.1f')} J and "
         f"{g('setup3.energy_j', '.1f')} J over {g('setup1.sim_s', '.0f')} s (coil I^2 R with "
         "R = 2 ohm, plus the servo model)", "the three runs above"),
        ("Setup 1 tracks better at higher frequencies (Suppl. Note 3)", "qualitative",
         f"MAE (mm) at periods {periods} s, {COMPARE_AMPLITUDE_M * 100:g} cm amplitude: "
         f"{cmp('mae_mm', '.3g')}. Energy (J): {cmp('energy_j', '.3g')}", "`sandbox compare`"),
        ("Two marbles track their own trajectories (Fig 8, Eq 19)", "proof of concept",
         f"MAE {g('two-marbles.marble0.mae_mm')} mm (marble 1) and "
         f"{g('two-marbles.marble1.mae_mm')} mm (marble 2); angles "
         f"{rng('two-marbles.magnet1_angle_deg', fmt='.0f', signed=False)} and "
         f"{rng('two-marbles.magnet2_angle_deg', fmt='.0f', signed=False)} deg, {tm_sat_text}",
         "`sandbox run two-marbles`"),
        ("Mixing: reciprocating motion while the centre moves (Fig 9a)", "tracks",
         f"MAE {g('mixing-a.mae_mm')} mm, current {rng('mixing-a.coil_current_a')} A "
         "(3 mm amplitude, see below)", "`sandbox run mixing-a`"),
        ("Mixing, centre approaching the magnet (Fig 9b)", "tracks",
         f"MAE {g('mixing-b.mae_mm')} mm, current {rng('mixing-b.coil_current_a')} A",
         "`sandbox run mixing-b`"),
        ("Carry: the FM grabs the liquid marble (Fig 10)", "attached at t = 18 s",
         f"attached at {g('carry.attached_at_s', '.2f')} s; the capillary pull before contact "
         f"and the grab show as a {g('carry.max_error_mm', '.1f')} mm excursion that the "
         "controller recovers from", "`sandbox run carry`"),
        ("Carry: the liquid marble moves with the FM", '"the same trajectory"',
         f"`nm_mae_mm` = {g('carry.nm_mae_mm')} mm from attachment to dispense; FM MAE "
         f"{g('carry.fm_mae_carrying_mm')} mm over the same span (the push of 60-"
         f"{g('carry.dispense_s', '.0f')} s and the carry to the dispense point included)",
         "`sandbox run carry`"),
        ("Carry: dispensed with 180 / 0 deg", "dispensed",
         f"{f['carry.n_attach']} attach and {f['carry.n_detach']} detach: the pair "
         f"held by its 9.25 uN attraction at contact is taken to x = -3 cm, the dispense starts "
         f"at {g('carry.dispense_at_s', '.1f')} s and the bond breaks at "
         f"{g('carry.detached_at_s', '.2f')} s near the left magnet (x = "
         f"{f['carry.nm_release_x_m'] * 100:.1f} cm), the only place it pulls hard enough; "
         f"the liquid marble leaves at {abs(f['carry.nm_release_speed_m_s']):.3f} m/s, the FM "
         f"is captured by the magnet at {g('carry.captured_at_s', '.2f')} s (by design) and "
         + ("the liquid marble is drawn back to it, re-attaching "
            if f.get("carry.outcome") == "reattached" else "the liquid marble ends ")
         + f"{g('carry.nm_drift_mm', '.1f')} mm from its release: without wall menisci (this "
         "idealised plant) no dispense with these actuators stays dispensed; on the rig preset "
         "the end wall's meniscus pushes it off the FM (issue 27; docs/fidelity.md: why)",
         "`sandbox run carry`"),
        ("Extract: needle penetrates, core extracted (Fig 11)", "all ferrofluid extracted",
         f"contact {g('extract.contact_at_s', '.2f')} s, penetration "
         f"{g('extract.penetration_at_s', '.2f')} s; the paper's pulled pipette (15 um tip, "
         f"6 mm taper to the 0.86 mm bore of 1.6 mm glass, 5 cm, "
         f"{f['extract.needle_capacity_m3'] * 1e9:.1f} uL) has taken up "
         f"{f['extract.extracted_fraction'] * 100:.1f} % of the core at "
         f"{g('extract.completed_at_s', '.1f')} s (outcome `{f['extract.outcome']}`, "
         f"tapered-bore Washburn law); volume conserved to "
         f"{f['extract.volume_conservation_rel_error']:.1e}",
         "`sandbox run extract`"),
        ("Setup 3 is robust to disturbances (its stable equilibrium)", "claimed",
         "partly: never captured and the smallest excursions under large disturbances, but "
         "Setup 1 tracks better under model uncertainty and moderate disturbances; see below",
         "`sandbox robust ...` (below)"),
    ]
    table = "\n".join(f"| {a} | {b} | {c} | {d} |" for a, b, c, d in rows)

    def rob(case: str, setup: int) -> str:
        k = f"robust.{case}.setup{setup}"
        n = f[f"{k}.runs"]
        return (f"MAE p50 {f[k + '.mae_mm_p50']:.3g} mm, p95 {f[k + '.mae_mm_p95']:.3g} mm, "
                f"mean {f[k + '.mae_mm_mean']:.3g} mm; lost {f[k + '.lost_fraction'] * 100:.0f} "
                f"%, captured {f[k + '.captured']}/{n}")

    case_text = {
        "a": "model uncertainty, small ripple force",
        "b": "ripple force 0.1 uN (about the control force)",
        "c": "ripple force 0.3 uN (beyond the actuators' authority)",
    }
    rtable = "\n".join(
        f"| {case_text[c]} | `{robust_command(c)}` | {rob(c, 1)} | {rob(c, 2)} | {rob(c, 3)} |"
        for c in ROBUST_CASES
    )
    c1, c3 = f["robust.c.setup1.mae_mm_p95"], f["robust.c.setup3.mae_mm_p95"]
    s2_pull = f"{abs(f['feasibility.s2_at90_near_n']) * 1e9:.0f}"
    s3_sat = f"{f['setup3.saturated_fraction'] * 100:.0f}"
    s3_margin = f"{f['feasibility.s3_margin']:.1f}"
    return f"""# Reproduction of the paper's claims

One row per claim of Sarkhosh et al. (the paper), the paper's figure beside the sandbox's and
the command that gave it. All runs are seeded (`--seed 0`, the default) and use the default
parameters (`docs/parameters.md`); the camera model adds 0.2 mm noise, one frame of latency
and 0.1 mm pixels at 30 fps. MAE is the mean absolute difference between the marble's true
position and the desired one over the run (the log also has the measured-position MAE,
`marbles.<i>.mae_measured_mm` in `metrics.json`).

This file is generated: `sandbox reproduce --out runs/reproduce --write-docs` reruns every
figure below and rewrites it and `docs/reproduction.json` (the figures it is made from);
figures of {date}. `tests/tasks/test_reproduction.py` checks that this file matches those
figures and that seeded runs still give the figures of the scenario and force-map rows.

| claim | paper | sandbox | command |
|---|---|---|---|
{table}

## Where the sandbox differs, and why

* **Setup 1 tracks better than the paper ({s1:.3f} against 0.47 mm).** The plant is what the
  paper models plus what it neglects in the magnetics, but not the rest of a real pool: no
  meniscus forces from the walls, no surface flows, a spherical marble with linear (Stokes)
  drag although Re is about 27 at the peak speed, a camera with white noise only. The Setup 1
  map is exact for this plant on the channel axis (uniform coil, magnet at 0 deg), so what is
  left is noise and latency.
* **Setup 2 is worse than Setup 1 for the paper's reason,** made visible: Eq 10 assumes
  `B = B_H`, but the magnet's own field adds an attraction that grows as r^-7 ({s2_pull} nN at
  x = -3 cm; at 90 deg the true force is that attraction, not zero). The controller's
  integral has to supply it, and its destabilising stiffness is close to |kp| at the near end
  of the stroke. (The physics notes' reference model, with a plant that also neglected the
  magnet's own field, found Setup 2 then tracks as well as Setup 1; the sandbox has no switch
  for that.)
* **Setup 3 saturates {s3_sat} % of the time** at the ends of the stroke, where the
  repulsion-only range 0 .. 90 deg gives the least margin ({s3_margin}x the needed force
  along the trajectory, `docs/parameters.md`). The paper does not give an MAE for Setup 3.
* **Capillary attraction is scaled** (`capillary.scale = 0.03`): the Cheerios law with the
  datasheet figures gives about 8 uN at contact, ten times the largest magnetic force of this
  layout, which would make the paper's dispense impossible. The paper's dispense working
  implies a much weaker attraction in its pool.
* **The needle sits at x = 4 cm**: closer to the right magnet the approach runs inside its
  capture range. The shell breaks when the tip presses harder than the core's Laplace
  pressure over its end face (0.24 uN, `needle.penetration_model = laplace`; no measured
  value exists, the wetting force 4.5-11 uN is an upper bound), below the 1.34 uN the
  magnets press with there. The uptake is the tapered-bore Washburn law in the paper's
  pipette (`needle.mode = pipette`) with the datasheet's upper viscosity, 5 mPa s, so its
  9 min are an upper estimate; the paper gives no time.
* **Fig 9's printed formulas are garbled** (`x_d = 0.1 t sin(2 pi t/6)` grows without bound and
  contradicts the caption). The captions are read as a centre moving at a constant rate
  (0 -> 2 cm over 20 s; 2 -> -1 cm over 30 s) plus a sine of period 6 s / 5 s. The amplitude is
  not stated; 3 mm is used (1 cm saturates the coils on the far side, where the force falls
  as r^-4).
* **The frequency comparison uses a 1 cm amplitude.** At Eq 15's 3 cm, the drag at the peak
  speed exceeds what any setup can give below a 25 s period and all three lose track.
* **Fig 3b's description puts the magnets the other way round** from Eq 11 and Section 3.1.3;
  the sandbox follows Eq 11: magnet 1 on the left pushes towards +x.
* **Energy** depends on the coil resistance (2 ohm, chosen) and a servo power model (0.05 W
  holding plus 0.2 mJ per degree, chosen); the paper reports only the ordering, which holds
  for any resistance because Setups 2 and 3 run 1.5 A all the time.

## Robustness: the claim that Setup 3's stable equilibrium makes it robust

Measured with `sandbox robust` ({ROBUST_RUNS} runs per setup, the same perturbations and
seeds for every setup; the plant is perturbed, the controller keeps the nominal model; "lost"
= captured by a magnet, saturated more than half the time, or an error above 10 mm at some
tick; MAE p50 and p95 are the median and the 95th percentile over the runs):

| case | command | Setup 1 | Setup 2 | Setup 3 |
|---|---|---|---|---|
{rtable}

So the sandbox supports the claim against Setup 2 (the other rotating-magnet setup, which
loses the marble to its magnet under disturbance) and, once disturbances exceed what the
actuators can correct, against Setup 1 too (Setup 3's excursions stay bounded: p95 {c3:.3g} mm
against {c1:.3g} mm). Within the actuators' authority the closed loop dominates and Setup 1,
with its exact map and larger force margin, tracks best. Note also that the rig's safe state
(coil current 0 after two missing frames, and the firmware watchdog) removes Setup 3's
stable point: with B_H = 0 only the magnets' own attraction is left.
"""


# ------------------------------------------------------------------------------ command


def collect(
    sections: Sequence[str],
    out_dir: Path,
    workers: int | None = None,
    log: Callable[[str], None] = lambda s: None,
) -> dict[str, Any]:
    """The figures of ``sections``, from seeded runs written under ``out_dir``."""
    f: dict[str, Any] = {}
    if "scenarios" in sections:
        log("scenarios: every scenario at its defaults, seed 0")
        f.update(scenario_figures(run_scenarios(out_dir / "scenarios")))
        f.update(feasibility_figures())
    if "forcemap" in sections:
        log("forcemap: Setup 3, Setup 1 at 1 A")
        f.update(forcemap_figures())
    if "compare" in sections:
        log(f"compare: periods {', '.join(f'{p:g}' for p in COMPARE_PERIODS_S)} s")
        f.update(compare_figures(out_dir / "compare"))
    if "robust" in sections:
        log(f"robust: {len(ROBUST_CASES)} cases x 3 setups x {ROBUST_RUNS} runs")
        f.update(robust_figures(out_dir, workers))
    return f


def load_figures(path: str | Path = FIGURES) -> dict[str, Any]:
    """Stored figures (``reproduction.json``); an empty dict if there are none yet."""
    p = Path(path)
    if not p.exists():
        return {}
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ConfigError(f"figures {str(p)!r}: cannot be read ({e})") from None


def add_reproduce_parser(sub) -> None:
    """Add ``reproduce`` to the ``sandbox`` subparsers."""
    s = sub.add_parser("reproduce", help="rerun the paper's claims, write docs/reproduction.md")
    s.add_argument("--out", required=True,
                   help="folder for reproduction.md and .json (the runs go in a temporary folder)")
    s.add_argument("--only", default=",".join(SECTIONS), metavar="SECTIONS",
                   help=f"sections to rerun, comma separated (default all: {','.join(SECTIONS)}); "
                   "the others keep their figures from docs/reproduction.json")
    from sandbox.argtypes import whole

    s.add_argument("--workers", type=whole(1, 4096, "processes"), default=None,
                   help="processes for the robust runs")
    s.add_argument("--write-docs", action="store_true",
                   help="also rewrite docs/reproduction.md and docs/reproduction.json")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_reproduce)


def cmd_reproduce(args: argparse.Namespace) -> int:
    """``sandbox reproduce``."""
    from sandbox.checks import output_dir
    from sandbox.tasks.runner import jsonable

    sections = [s.strip() for s in args.only.split(",") if s.strip()]
    bad = [s for s in sections if s not in SECTIONS]
    if not sections or bad:
        raise ConfigError(f"--only {args.only!r}: sections are {', '.join(SECTIONS)}")
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers {args.workers}: need at least 1")
    out = output_dir(args.out)
    log = (lambda s: None) if args.quiet else (lambda s: print(s, flush=True))
    figures = load_figures()
    with tempfile.TemporaryDirectory(dir=out) as tmp:
        figures.update(collect(sections, Path(tmp), args.workers, log))
    figures["generated"] = datetime.date.today().isoformat()
    missing = [s for s in SECTIONS if not any(k.startswith(_PREFIX[s]) for k in figures)]
    if missing:
        raise ConfigError(f"no figures for {', '.join(missing)}: rerun with --only including them")
    text = reproduction_markdown(figures)
    blob = json.dumps(jsonable(figures), indent=1, sort_keys=True) + "\n"
    (out / "reproduction.json").write_text(blob)
    (out / "reproduction.md").write_text(text)
    written = [out / "reproduction.md", out / "reproduction.json"]
    if args.write_docs:
        DOC.write_text(text)
        FIGURES.write_text(blob)
        written += [DOC, FIGURES]
    print("wrote " + ", ".join(str(p) for p in written))
    return 0


_PREFIX = {"scenarios": "setup1.", "forcemap": "forcemap.", "compare": "compare.",
           "robust": "robust."}


