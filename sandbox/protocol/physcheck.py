"""The physical check of a protocol, before anything runs.

Along each step's planned path (:func:`sandbox.protocol.plan.segment`, the run's own), the
force the marble needs, ``F = m a + c v`` with the mass and Stokes drag of the FM and of the
liquid marble it carries, against the force the setup's actuation map can give there
(``force_bounds``: the current limit in Setup 1, the angle box in Setups 2 and 3; for two FMs
the cosines ``C = R^-1 (F - f0)`` of Eq 16-18 must stay within [-1, 1], and the map's
conditioning along both paths is reported). Positions where no actuator setting holds the
marble (zero force outside the reachable range) are a magnet's capture range. A dispense is
checked against the pair's pull-off force, an extraction against the needle's capacity.

The margin of a step is the least ratio, along its path, of the force available in the
needed direction to the force needed (>= 1.5: ``ok``; 1 to 1.5: ``tight``; below 1, or a
capture range: ``fail``). A failing step names the reason and the nearest feasible change.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from sandbox.params import Params
from sandbox.protocol import plan
from sandbox.protocol.schema import Parsed, Step

OK_MARGIN = 1.5
#: Condition number of the two-marble map above which a parallel step is ``tight``.
COND_TIGHT = 100.0
#: Planned time step of the path samples, s.
DT_S = 0.1


def _drag_mass(params: Params, kind: str, volume_m3: float) -> tuple[float, float]:
    """Stokes drag coefficient (N s/m) and mass (kg) of a marble (the world's formulas)."""
    from sandbox.physics import drag_coefficient_n_s_per_m, sphere_radius_m

    blk = params.marble if kind == "ferrofluid" else params.liquid
    r = sphere_radius_m(volume_m3)
    c = drag_coefficient_n_s_per_m(blk.beta, r, blk.viscosity_pa_s)
    return c, blk.density_kg_m3 * volume_m3


class _Planner:
    def __init__(self, parsed: Parsed, params: Params):
        from sandbox.protocol.runtime import _Env, actuation_map, layout_of

        self.parsed, self.params = parsed, params
        self.env = _Env(parsed, params)
        self.amap = actuation_map(parsed, params)
        self.array = parsed.layout is not None  # an actuator array's allocation (N FMs)
        self.two = len(self.env.fms) == 2 and not self.array
        if self.array:  # the check's own copy, one solve per 0.1 s sample (its slew box)
            from sandbox.arrays.allocation import array_map_for

            self.check_map = array_map_for(layout_of(parsed, params), params, period_s=DT_S)
        self.vol = {m.id: m.volume_m3 or (params.marble.volume_m3 if m.kind == "ferrofluid"
                                          else params.liquid.volume_m3) for m in parsed.marbles}
        self.kind = {m.id: m.kind for m in parsed.marbles}
        self.x = {m.id: m.x_m for m in parsed.marbles}  # planned positions now
        self.bonds: dict[str, str] = {}  # FM -> its attached liquid marble
        self.t = 0.0
        self.paths: dict[str, list[tuple[float, float]]] = {m.id: [(0.0, m.x_m)]
                                                             for m in parsed.marbles}
        self._world: Any = None
        self._models: dict[int, Any] = {}

    # --- the force the setup produces (its field model, the world's), over the commands the
    # controller's map may give: the current limit (Setup 1), the angle box (Setups 2, 3)
    def bounds(self, x: np.ndarray, setup: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Least and greatest F_x (N) on the FM at positions ``x`` (m) over the actuator box."""
        from sandbox.magnetics.actuation import build_actuation_map
        from sandbox.magnetics.model import build_field_model

        setup = setup or self.parsed.setup
        if setup not in self._models:
            self._models[setup] = (build_actuation_map(self.params, setup),
                                   build_field_model(self.params, setup))
        amap, model = self._models[setup]
        c = self.params.coil
        if setup == 1:
            cmds = [(i, ()) for i in np.linspace(-amap.max_current_a, amap.max_current_a, 9)]
        else:
            angs = np.linspace(amap.angle_min_deg, amap.angle_max_deg, 7)
            cmds = ([(c.fixed_current_a, (a,)) for a in angs] if setup == 2 else
                    [(c.fixed_current_a, (a, b)) for a in angs for b in angs])
        x = np.asarray(x, float)
        pts = np.column_stack([x, np.zeros_like(x), np.zeros_like(x)])
        vol = np.full(len(x), self.vol[self.env.fms[0]])
        fs = []
        for cur, angles in cmds:
            model.set_actuators(cur, angles)
            fs.append(model.marble_forces(pts, vol)[:, 0])
        f = np.array(fs)
        return f.min(axis=0), f.max(axis=0)

    def field_force(self, x: np.ndarray, current_a: float, angles: tuple) -> np.ndarray:
        """F_x (N) on the FM at ``x`` (m) for one actuator setting (the field model)."""
        self.bounds(np.zeros(1))  # builds the model
        model = self._models[self.parsed.setup][1]
        model.set_actuators(current_a, angles)
        x = np.asarray(x, float)
        pts = np.column_stack([x, np.zeros_like(x), np.zeros_like(x)])
        return model.marble_forces(pts, np.full(len(x), self.vol[self.env.fms[0]]))[:, 0]

    def attach_time(self, fm: str, lm: str, traj: Any, t0: float, t1: float) -> tuple[float,
                                                                                     list]:
        """When the liquid marble ``lm`` touches ``fm`` following ``traj``: the free liquid
        marble drawn by the pair's Cheerios attraction (the world's formula, its cut-off),
        overdamped; s (NaN if not within ``t1``) and its planned path."""
        from sandbox.world.capillary_law import cheerios_force_n

        w = self.world()
        mb = dict(zip((m.id for m in self.parsed.marbles), w.bodies.marbles, strict=True))
        a, b = mb[fm], mb[lm]
        cp, ch = self.params.capillary, self.params.channel
        c_lm, _ = _drag_mass(self.params, "liquid", self.vol[lm])
        x_lm = self.x[lm]
        path: list[tuple[float, float]] = []
        t, dt = t0, 0.02
        end = min(t1, t0 + 600.0)
        while t <= end:
            xf = traj(t)[0]
            d = abs(x_lm - xf)
            if d <= a.radius + b.radius:
                return t, path
            if cp.enabled and d < cp.cutoff_m:
                f = cp.scale * cheerios_force_n(d, a.radius, b.radius, a.sigma, b.sigma,
                                                ch.surface_tension_n_m, w.capillary_length_m)
                x_lm -= math.copysign(min(f / c_lm * dt, d - a.radius - b.radius), x_lm - xf)
            path.append((t, x_lm))
            t += dt
        return math.nan, path

    def first_attach(self, t0: float, t1: float) -> tuple[float, tuple[str, str] | None]:
        """The first (FM, liquid marble) pair the attraction closes with every FM holding:
        its time (s) and ids, bonded in the plan; (NaN, None) if none before ``t1``."""
        from sandbox.control.trajectories import Constant

        best: tuple[float, tuple[str, str] | None, list] = (math.inf, None, [])
        for fm in self.env.fms:
            if fm in self.bonds:
                continue
            for lm in (m for m, k in self.kind.items() if k == "liquid"):
                if lm in self.bonds.values():
                    continue
                t, path = self.attach_time(fm, lm, Constant(self.x[fm]), t0, t1)
                if math.isfinite(t) and t < best[0]:
                    best = (t, (fm, lm), path)
        t, pair, path = best
        if pair is None:
            return math.nan, None
        self.paths[pair[1]].extend(path)
        if path:
            self.x[pair[1]] = path[-1][1]
        self.bonds[pair[0]] = pair[1]
        return t, pair

    # --- the world's own figures (needle capacity, pull-off), made once, never stepped
    def world(self) -> Any:
        if self._world is None:
            from sandbox.protocol.runtime import make_world

            self._world = make_world(self.parsed, self.params)
        return self._world

    def _cm(self, fm: str) -> tuple[float, float]:
        c, m = _drag_mass(self.params, "ferrofluid", self.vol[fm])
        lm = self.bonds.get(fm)
        if lm is not None:
            c2, m2 = _drag_mass(self.params, "liquid", self.vol[lm])
            c, m = c + c2, m + m2
        return c, m

    def _record(self, fm: str, ts: np.ndarray, xs: np.ndarray) -> None:
        self.paths[fm].extend(zip(ts.tolist(), xs.tolist(), strict=True))
        lm = self.bonds.get(fm)
        if lm is not None:  # the cargo rides along at its offset
            off = self.x[lm] - self.x[fm]
            self.paths[lm].extend(zip(ts.tolist(), (xs + off).tolist(), strict=True))
            self.x[lm] = float(xs[-1] + off)
        self.x[fm] = float(xs[-1])

    def margin(self, need: dict[str, np.ndarray], xs: dict[str, np.ndarray],
               setup: int | None = None) -> dict[str, Any]:
        """Least available/needed force ratio along the samples, the worst point, capture."""
        if self.array and setup is None:
            return self.array_margin(need, xs)
        if not self.two:
            (fm,) = need
            f, x = need[fm], xs[fm]
            lo, hi = self.bounds(x, setup)
            ratio = np.full(len(f), np.inf)
            pos, neg = f > 0, f < 0
            ratio[pos] = hi[pos] / f[pos]
            ratio[neg] = lo[neg] / f[neg]
            inside = (lo <= f) & (f <= hi)
            ratio[~inside] = np.minimum(ratio[~inside], 0.999 * np.where(
                np.isfinite(ratio[~inside]), ratio[~inside], 1.0))
            capture = (lo > 0) | (hi < 0)
            k = int(np.argmin(ratio)) if len(ratio) else 0
            return {"ratio": float(ratio.min()) if len(ratio) else math.inf, "k": k,
                    "need_n": float(f[k]) if len(f) else 0.0,
                    "avail_n": float(hi[k] if f[k] >= 0 else lo[k]) if len(f) else 0.0,
                    "capture": bool(capture.any()),
                    "capture_x_m": float(x[int(np.argmax(capture))]) if capture.any() else None}
        from sandbox.magnetics.onaxis import svd2

        a, b = self.env.fms
        n = len(need[a])
        ratio = np.full(n, np.inf)
        cond = np.zeros(n)
        for k in range(n):
            xx = [float(xs[a][k]), float(xs[b][k])]
            f0, r = self.amap.force_matrix(xx)
            (r00, r01), (r10, r11) = r.tolist()
            det = r00 * r11 - r01 * r10
            s_max, s_min, _, _ = svd2(r00, r01, r10, r11)
            cond[k] = s_max / s_min if s_min > 0 else math.inf
            if det == 0.0:
                ratio[k] = 0.0
                continue
            g0, g1 = float(need[a][k] - f0[0]), float(need[b][k] - f0[1])
            c0, c1 = (r11 * g0 - r01 * g1) / det, (-r10 * g0 + r00 * g1) / det
            cmax = max(abs(c0), abs(c1))
            ratio[k] = 1.0 / cmax if cmax > 0 else math.inf
        k = int(np.argmin(ratio))
        return {"ratio": float(ratio[k]), "k": k, "need_n": float(max(abs(need[a][k]),
                abs(need[b][k]))), "avail_n": math.nan, "capture": False, "capture_x_m": None,
                "condition_max": float(cond.max())}

    def array_margin(self, need: dict[str, np.ndarray],
                     xs: dict[str, np.ndarray]) -> dict[str, Any]:
        """An actuator array (``layout``): at each sample, every FM's ratio of the force its
        allocation can give it alone (:meth:`ArrayMap.force_bounds`, over the actuators' box)
        to the force it needs, the least over the FMs; then capped by the joint solve (the
        allocation asked for every FM's force at once, :meth:`ArrayMap.command`): 1.5 times
        the need not met caps it at 1.25 (``tight``), the need itself not met at 0.99
        (``fail``)."""
        fms = self.env.fms
        n = len(need[fms[0]])
        amap = self.check_map
        amap.reset()
        ratio = np.full(n, np.inf)
        worst = [0] * n
        capture = np.zeros(n, bool)
        lo_k, hi_k = np.zeros(n), np.zeros(n)
        for k in range(n):
            x = np.array([float(xs[m][k]) for m in fms])
            f = np.array([float(need[m][k]) for m in fms])
            lo, hi = amap.force_bounds(x)
            r = np.full(len(fms), np.inf)
            r[f > 0] = hi[f > 0] / f[f > 0]
            r[f < 0] = lo[f < 0] / f[f < 0]
            capture[k] = bool(((lo > 0) | (hi < 0)).any())
            j = int(np.argmin(r))
            worst[k], ratio[k] = j, float(r[j])
            lo_k[k], hi_k[k] = lo[j], hi[j]
            if ratio[k] >= 1.0 and amap.command(OK_MARGIN * f, x).saturated:
                ratio[k] = min(ratio[k], 1.25)
                if amap.command(f, x).saturated:
                    ratio[k] = min(ratio[k], 0.99)
        k = int(np.argmin(ratio)) if n else 0
        fm = fms[worst[k]] if n else fms[0]
        f_k = float(need[fm][k]) if n else 0.0
        return {"ratio": float(ratio[k]) if n else math.inf, "k": k, "need_n": f_k,
                "avail_n": float(hi_k[k] if f_k >= 0 else lo_k[k]) if n else 0.0,
                "capture": bool(capture.any()), "worst_marble": fm,
                "capture_x_m": float(xs[fm][int(np.argmax(capture))]) if capture.any() else None}

    # --- one step
    def step(self, step: Step) -> dict[str, Any]:
        t0 = self.t
        x0 = {fm: self.x[fm] for fm in self.env.fms}
        rec: dict[str, Any] = {"step": step.label, "kind": step.kind, "name": step.name,
                               "marbles": step.marbles(), "t_start_s": t0,
                               "x_start_m": {m: self.x[m] for m in step.marbles()},
                               "on_failure": step.on_failure, "retries": step.retries,
                               "notes": []}
        subs = step.steps if step.kind == "parallel" else (step,)
        segs: dict[str, tuple[Step, plan.Segment]] = {}
        problems: list[str] = []
        for s in subs:
            fm = s.marble
            if fm is None:
                continue
            contact = None
            if s.kind == "fetch":
                contact = self.env.contact_m(fm, s.args["target"], self.x[fm],
                                             self.x[s.args["target"]])
            needle = self.env.needle_target_m(fm) if s.kind == "extract" else None
            seg = plan.segment(s, self.x[fm], t0, contact, needle)
            if s.kind == "fetch":  # the attach, with the attraction's reach
                tgt = s.args["target"]
                end = seg.t_end_s if math.isfinite(seg.t_end_s) else t0 + 600.0
                t_att, lm_path = self.attach_time(fm, tgt, seg.traj, t0, end + 30.0)
                if lm_path:
                    cut = [p for p in lm_path if not (p[0] > t_att)]
                    self.paths[tgt].extend(cut)
                    self.x[tgt] = cut[-1][1] if cut else self.x[tgt]
                from dataclasses import replace

                seg = replace(seg, t_event_s=t_att)
            segs[fm] = (s, seg)
            cargo = s.args.get("cargo")
            if cargo is not None and self.bonds.get(fm) != cargo:
                problems.append(f"cargo {cargo!r} is not attached to {fm!r} here (fetch it "
                                "first)")
        # the planned end of each branch and the motion's end
        ends, t_motion = [], t0
        for s, seg in segs.values():
            t_m = seg.t_end_s if math.isfinite(seg.t_end_s) else (
                seg.t_event_s if math.isfinite(seg.t_event_s) else t0 + 60.0)
            if s.kind == "fetch" and math.isfinite(seg.t_event_s):
                t_m = min(t_m, seg.t_event_s)
            t_motion = max(t_motion, t_m)
            ends.append(self._end_of(s, seg, t_m))
        if not segs or (step.kind == "wait" and "event" in step.args):  # every FM holds
            a = step.args
            ends.append(t0 + a["duration_s"] if "duration_s" in a else t0)
            if a.get("event") == "attach":  # which free pair the attraction closes first
                t_att, pair = self.first_attach(t0, t0 + (step.timeout_s or 60.0))
                if pair is None:
                    problems.append("no pair is expected to attach within the timeout (the "
                                    "marbles are beyond the attraction's reach)")
                else:
                    ends.append(t_att)
                    rec["notes"].append(f"{pair[1]!r} planned to attach to {pair[0]!r} at "
                                        f"{t_att:.1f} s")
            elif "event" in a:
                rec["notes"].append(f"ends on the first {a['event']} event (<= timeout)")
        t_end = max(ends) if ends else t0
        # force along the motion: every FM (a marble without a step holds)
        n = max(int(math.ceil((t_motion - t0) / DT_S)), 1) + 1
        ts = np.linspace(t0, max(t_motion, t0 + 1e-6), n)
        need, xs = {}, {}
        for fm in self.env.fms:
            if fm in segs:
                tr = segs[fm][1].traj
                arr = np.array([tr(float(t)) for t in ts])
            else:
                arr = np.column_stack([np.full(n, x0[fm]), np.zeros(n), np.zeros(n)])
            c, m = self._cm(fm)
            need[fm] = m * arr[:, 2] + c * arr[:, 1]
            xs[fm] = arr[:, 0]
        mg = self.margin(need, xs)
        rec["margin"] = mg["ratio"]
        rec["need_n"], rec["avail_n"] = mg["need_n"], mg["avail_n"]
        if "condition_max" in mg:
            rec["condition_max"] = mg["condition_max"]
        verdict = "ok" if mg["ratio"] >= OK_MARGIN else "tight" if mg["ratio"] >= 1.0 else "fail"
        reason, change = "", ""
        k = mg["k"]
        if mg["capture"]:
            verdict, rec["margin"] = "fail", 0.0
            xc = mg["capture_x_m"]
            reason = (f"x = {xc * 100:.2f} cm is inside a magnet's capture range: no actuator "
                      "setting holds the marble there")
            if self.array:
                change = "keep the marbles farther from the array's magnets"
            else:
                lo, hi = self.holdable()
                change = f"keep the marble within x = {lo * 100:.2f} .. {hi * 100:.2f} cm"
        elif verdict == "fail":
            fm = mg.get("worst_marble") or next(iter(segs), self.env.fms[0])
            where = f"x = {xs[fm][k] * 100:.2f} cm, t = {ts[k]:.1f} s"
            if self.array:
                what = (f"needs {abs(mg['need_n']) * 1e6:.3g} uN" if mg["need_n"] != 0.0
                        else "held")
                reason = (f"{fm!r} {what} at {where}: the array's allocation cannot give "
                          "every marble its force at once"
                          + (f" (alone it gives at most {abs(mg['avail_n']) * 1e6:.3g} uN that "
                             "way)" if mg["ratio"] < 0.99 else ""))
            elif self.two:
                reason = (f"needs cos(theta) = {1 / max(mg['ratio'], 1e-12):.2f} of a magnet "
                          f"(|cos| <= 1) at {where} (Eq 16-18)")
            else:
                reason = (f"needs {abs(mg['need_n']) * 1e6:.3g} uN at {where}, the setup gives "
                          f"at most {abs(mg['avail_n']) * 1e6:.3g} uN that way")
            change = self.nearest_change(step, segs, x0, t0)
        if "condition_max" in mg:  # Eq 16-18 along both paths
            near = mg["condition_max"] > COND_TIGHT
            if near and verdict == "ok":
                verdict = "tight"
            rec["notes"].append(f"two-marble map condition number up to "
                                f"{mg['condition_max']:.3g}"
                                + (" (the marbles near each other)" if near else ""))
        # per-kind checks (the world's figures)
        for fm, (s, _) in segs.items():
            v, why, ch = self.kind_check(s, fm)
            if v == "fail" or (v == "tight" and verdict == "ok"):
                verdict = v
            if why and v == "fail":
                reason, change = why, ch
            elif why:
                rec["notes"].append(why + (f" ({ch})" if ch else ""))
        if problems:
            verdict, reason, change = "fail", problems[0], "add a fetch step before it"
        # advance the plan
        for fm, (s, seg) in segs.items():
            tt = np.linspace(t0, t_end, max(int((t_end - t0) / DT_S), 1) + 1)
            self._record(fm, tt, np.array([seg.traj(float(t))[0] for t in tt]))
            if s.kind == "fetch":
                self.bonds[fm] = s.args["target"]
            if s.kind == "dispense":
                self.bonds.pop(fm, None)
        self.t = t_end
        rec.update({
            "t_end_s": t_end, "duration_s": t_end - t0,
            "x_end_m": {m: self.x[m] for m in step.marbles()},
            "verdict": verdict, "reason": reason, "change": change,
            "event_bound": any(seg.event_bound for _, seg in segs.values()) or "event" in
            step.args,
        })
        to = step.timeout_s
        if to is None:
            to = max((plan.default_timeout_s(s, seg, t0, s.args.get("settle_s", plan.SETTLE_S))
                      for s, seg in segs.values()), default=step.args.get("duration_s", 0) + 1.0
                     if "event" not in step.args else 60.0)
        rec["timeout_s"] = to
        if to < t_end - t0 - 1e-9 and verdict != "fail":
            verdict = rec["verdict"] = "fail"
            rec["reason"] = f"timeout_s = {to:g} s is shorter than the planned {t_end - t0:.1f} s"
            rec["change"] = f"timeout_s >= {math.ceil(t_end - t0 + 1):g}"
        return rec

    def _end_of(self, s: Step, seg: plan.Segment, t_m: float) -> float:
        a = s.args
        if s.kind == "dispense":
            return seg.t_event_s + a.get("settle_s", plan.SETTLE_S)
        if s.kind == "extract":
            return seg.t_end_s + self.extract_s(s)
        if s.kind == "fetch":
            return seg.t_event_s if math.isfinite(seg.t_event_s) else t_m
        return t_m

    def extract_s(self, s: Step) -> float:
        nd = self.params.needle
        vol = s.args.get("volume_m3", self.vol[s.marble])  # type: ignore[index]
        if nd.mode == "constant":
            return vol / nd.rate_m3_s
        return plan.EXTRACT_S

    def holdable(self) -> tuple[float, float]:
        """The positions (m) where some actuator setting holds the (single) FM at rest."""
        half = self.params.channel.half_length_m - max(self.env.radius.values())
        xs = np.linspace(-half, half, 721)
        lo, hi = self.bounds(xs)
        ok = (np.asarray(lo) <= 0) & (np.asarray(hi) >= 0)
        if not ok.any():
            return (math.nan, math.nan)
        return float(xs[ok].min()), float(xs[ok].max())

    def nearest_change(self, step: Step, segs: dict, x0: dict, t0: float) -> str:
        """The nearest feasible change: every path of the step slower (speed, duration,
        period) or a smaller amplitude by one factor, found by bisection on this check; else
        another setup; else where the marble can be held."""
        if not segs:
            return "slower paths (longer duration_s)"
        if self.array:  # each trial is a solve per sample: not searched
            return "slower paths, or the marbles farther apart and from the array's magnets"
        subs = {fm: s for fm, (s, _) in segs.items()}
        keys = ("amplitude_m", "period_s", "speed_m_s", "duration_s", "approach_s")

        def ratio(args: dict[str, dict[str, Any]], setup: int | None = None) -> float:
            trs = {}
            end = t0
            for fm, s in subs.items():
                s2 = Step(s.kind, s.label, s.marble, args[fm])
                contact = None
                if s.kind == "fetch":
                    contact = self.env.contact_m(fm, s.args["target"], x0[fm],
                                                 self.x[s.args["target"]])
                sg = plan.segment(s2, x0[fm], t0, contact,
                                  self.env.needle_target_m(fm) if s.kind == "extract" else None)
                trs[fm] = sg.traj
                end = max(end, sg.t_end_s if math.isfinite(sg.t_end_s) else t0 + 60.0)
            ts = np.linspace(t0, max(end, t0 + 1e-6), 400)
            need, xs = {}, {}
            for fm in self.env.fms:
                if fm in trs:
                    arr = np.array([trs[fm](float(t)) for t in ts])
                else:
                    arr = np.column_stack([np.full(len(ts), x0[fm]), np.zeros((len(ts), 2))])
                c, m = self._cm(fm)
                need[fm], xs[fm] = m * arr[:, 2] + c * arr[:, 1], arr[:, 0]
            return self.margin(need, xs, setup)["ratio"]

        def scaled(f: float) -> dict[str, dict[str, Any]]:
            out = {}
            for fm, s in subs.items():
                a, b = s.args, dict(s.args)
                if s.kind == "mix":
                    b["amplitude_m"] = a["amplitude_m"] * f
                elif a.get("shape") == "sine":
                    b["period_s"] = a["period_s"] / f
                elif "speed_m_s" in a:
                    b["speed_m_s"] = a["speed_m_s"] * f
                elif "duration_s" in a:
                    b["duration_s"] = a["duration_s"] / f
                elif "approach_s" in a:
                    b["approach_s"] = a["approach_s"] / f
                out[fm] = b
            return out

        lo_f, hi_f = 1e-3, 1.0
        if ratio(scaled(lo_f)) >= OK_MARGIN:
            for _ in range(14):  # the factor to 0.05 %
                mid = math.sqrt(lo_f * hi_f)
                if ratio(scaled(mid)) >= OK_MARGIN:
                    lo_f = mid
                else:
                    hi_f = mid
            changes = []
            for fm, b in scaled(lo_f).items():
                a = subs[fm].args
                key = next((k for k in keys if k in b and b[k] != a.get(k)), None)
                if key is None:
                    continue
                op = "<=" if key in ("amplitude_m", "speed_m_s") else ">="
                unit = {"amplitude_m": "m", "period_s": "s", "speed_m_s": "m/s",
                        "duration_s": "s", "approach_s": "s"}[key]
                pre = f"step {subs[fm].label}: " if step.kind == "parallel" else ""
                changes.append(f"{pre}{key} {op} {b[key]:.4g} {unit}")
            if changes:
                return ", ".join(changes)
        if step.kind == "parallel":
            return "the marbles farther apart (no slower paths fit)"
        others = []
        plain = {fm: dict(s.args) for fm, s in subs.items()}
        for setup in (1, 2, 3):
            if setup == self.parsed.setup:
                continue
            r = ratio(plain, setup)
            if r >= OK_MARGIN:
                others.append(f"Setup {setup} (margin {r:.2g})")
        if others:
            return "another setup: " + ", ".join(others)
        return "no slower path fits: the path passes where the setup cannot hold the marble"

    def kind_check(self, s: Step, fm: str) -> tuple[str, str, str]:
        """Needle capacity for an extract, the pull-off for a dispense: (verdict, why, change)."""
        if s.kind == "extract":
            w = self.world()
            cap = float(w.needle_capacity_m3) - float(self.params.needle.prefill_m3)
            want = s.args.get("volume_m3", self.vol[fm])
            until = s.args.get("until", "either")
            if "volume_m3" in s.args and want > cap:
                nd = self.params.needle
                longer = nd.length_m * (want + nd.prefill_m3) / max(cap + nd.prefill_m3, 1e-30)
                return ("fail", f"the needle holds {cap * 1e9:.3g} uL, {want * 1e9:.3g} uL asked",
                        f"volume_m3 <= {cap:.3g} or a longer needle (length_m >= "
                        f"{longer * 1.05:.3g} m)")
            if "volume_m3" in s.args and want > self.vol[fm]:
                return ("fail", f"the marble holds {self.vol[fm] * 1e9:.3g} uL, "
                        f"{want * 1e9:.3g} uL asked", f"volume_m3 <= {self.vol[fm]:.3g}")
            if until == "complete" and self.vol[fm] > cap:
                return ("fail", f"the needle fills ({cap * 1e9:.3g} uL) before the core "
                        f"({self.vol[fm] * 1e9:.3g} uL) drains", "until = \"full\" or a longer "
                        "needle")
            if self.vol[fm] > cap:
                return ("ok", f"the needle fills ({cap * 1e9:.3g} uL) before the core drains",
                        "")
            return ("ok", f"needle capacity {cap * 1e9:.3g} uL >= {want * 1e9:.3g} uL", "")
        if s.kind == "dispense":
            return self.dispense_check(s, fm)
        return ("ok", "", "")

    def dispense_check(self, s: Step, fm: str) -> tuple[str, str, str]:
        from sandbox.magnetics.plant_io import ActuatorCommand
        from sandbox.world.bonds import pull_off_n

        lm = s.args["cargo"]
        w = self.world()
        mb = {m.id: mk for m, mk in zip(self.parsed.marbles, w.bodies.marbles, strict=True)}
        # the bond at contact, the pair's own pull-off (the world's formula)
        limit = pull_off_n(w, mb[fm], mb[lm])
        if "side" in s.args:
            side = 1.0 if s.args["side"] == "right" else -1.0
        else:
            side = 1.0 if self.x[lm] >= self.x[fm] else -1.0
        angles = (180.0, 0.0) if side > 0 else (0.0, 180.0)
        cmd = ActuatorCommand(self.params.coil.fixed_current_a, angles)
        c1, _ = _drag_mass(self.params, "ferrofluid", self.vol[fm])
        c2, _ = _drag_mass(self.params, "liquid", self.vol[lm])
        half = self.params.channel.half_length_m - self.env.radius[fm]
        xs = np.linspace(self.x[fm], -side * half, 400)
        f = np.abs(self.field_force(xs, cmd.coil_current_a, cmd.magnet_angles_deg))
        tension = f * c2 / (c1 + c2)  # pulling one marble of a free pair (world.bonds)
        ok = tension >= limit
        if ok[0]:
            return ("ok", f"the magnets pull the bond with {tension[0] * 1e6:.3g} uN >= its "
                    f"pull-off {limit * 1e6:.3g} uN here", "")
        if ok.any():
            xb = float(xs[int(np.argmax(ok))])
            return ("ok", f"the bond (pull-off {limit * 1e6:.3g} uN) breaks near x = "
                    f"{xb * 100:.1f} cm, on the way to the magnet (the FM is captured there, "
                    "by design: Fig 10)", "")
        return ("fail", f"the magnets pull the bond with at most {tension.max() * 1e6:.3g} uN, "
                f"below its pull-off {limit * 1e6:.3g} uN", "dispense nearer a magnet")


def build_plan(parsed: Parsed, params: Params) -> dict[str, Any]:
    """The plan: every step's planned times, positions, margin and verdict, and the planned
    path of every marble (``paths``: ``t_s``, ``x_m``)."""
    pl = _Planner(parsed, params)
    steps = [pl.step(s) for s in parsed.steps]
    bad = [r for r in steps if r["verdict"] == "fail"]
    return {
        "protocol": parsed.name,
        "setup": parsed.setup,
        "marbles": [{"id": m.id, "kind": m.kind, "x_m": m.x_m, "volume_m3": pl.vol[m.id],
                     "label": m.label} for m in parsed.marbles],
        "steps": steps,
        "total_s": pl.t,
        "verdict": "fail" if bad else ("tight" if any(r["verdict"] == "tight" for r in steps)
                                       else "ok"),
        "paths": {m: {"t_s": [p[0] for p in v], "x_m": [p[1] for p in v]}
                  for m, v in pl.paths.items()},
    }


def table(pl: dict[str, Any]) -> str:
    """The check's table (step, marbles, start, end, duration, margin, verdict) and reasons."""
    head = (f"{'step':<6} {'do':<9} {'marbles':<14} {'start s':>8} {'end s':>8} {'x0 mm':>7} "
            f"{'x1 mm':>7} {'dur s':>7} {'margin':>7}  verdict")
    lines = [head, "-" * len(head)]
    for r in pl["steps"]:
        first = r["marbles"][0] if r["marbles"] else None
        x0 = r["x_start_m"].get(first, math.nan) if first else math.nan
        x1 = r["x_end_m"].get(first, math.nan) if first else math.nan
        mg = r["margin"]
        mgs = ">100" if mg > 100 else f"{mg:.2f}"
        dur = f"{r['duration_s']:.1f}" + ("*" if r["event_bound"] else "")
        x0s = "-" if math.isnan(x0) else f"{x0 * 1e3:.1f}"
        x1s = "-" if math.isnan(x1) else f"{x1 * 1e3:.1f}"
        lines.append(f"{r['step']:<6} {r['kind']:<9} {','.join(r['marbles'])[:14] or 'all':<14} "
                     f"{r['t_start_s']:>8.1f} {r['t_end_s']:>8.1f} {x0s:>7} "
                     f"{x1s:>7} {dur:>7} {mgs:>7}  {r['verdict']}")
        if r["reason"]:
            lines.append(f"       reason: {r['reason']}")
        if r["change"]:
            lines.append(f"       nearest feasible change: {r['change']}")
        for n in r["notes"]:
            lines.append(f"       note: {n}")
    lines.append(f"total planned duration {pl['total_s']:.1f} s (* ends on an event: planned "
                 f"estimate); verdict {pl['verdict'].upper()}")
    return "\n".join(lines)


def write_plan(pl: dict[str, Any], path: Path) -> None:
    from sandbox.tasks.runner import jsonable

    path.write_text(json.dumps(jsonable(pl), indent=2))


def plot_timeline(pl: dict[str, Any], path: Path, log: Path | None = None) -> None:
    """Planned position against time, one line per marble, step boundaries marked; with
    ``log`` (a run's ``log.csv``), the run's positions over it (dashed)."""
    from sandbox.plots import _plt

    plt = _plt()
    fig, ax = plt.subplots(figsize=(10, 4), dpi=110)
    colours = {}
    for m in pl["marbles"]:
        p = pl["paths"][m["id"]]
        (ln,) = ax.plot(np.array(p["t_s"]), np.array(p["x_m"]) * 100,
                        label=f"{m['id']} ({m['kind']}) planned")
        colours[m["id"]] = ln.get_color()
    if log is not None and Path(log).is_file():
        import csv

        with open(log, newline="") as fh:
            rows = list(csv.DictReader(fh))
        if rows:
            t = np.array([float(r["t_s"]) for r in rows])
            for i, m in enumerate(pl["marbles"]):
                col = f"x{i}_true_m" if rows[0].get(f"x{i}_true_m", "nan") != "nan" else \
                    f"x{i}_meas_m"
                if col in rows[0]:
                    x = np.array([float(r[col]) for r in rows])
                    ax.plot(t, x * 100, "--", color=colours[m["id"]], lw=1,
                            label=f"{m['id']} run")
    for r in pl["steps"]:
        ax.axvline(r["t_start_s"], color="0.8", lw=0.8)
        ax.text(r["t_start_s"], ax.get_ylim()[1], f" {r['step']} {r['kind']}", fontsize=7,
                va="top", rotation=90, color="red" if r["verdict"] == "fail" else "0.3")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("x (cm)")
    ax.set_title(f"Protocol {pl['protocol']} (Setup {pl['setup']}): verdict {pl['verdict']}")
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
