"""Issue 25: MPC's plans are one tick kernel over entries (``mpc._mpc_tick``, one marble;
``mpc._mpc2_tick``, two marbles, two entries a member).

* each kernel compiled by numba gives the bits of its Python source (on arrays), and the
  Python source on lists (a run alone) gives the same bits as on arrays, edge cases mixed in
  (bounds that pin the plan, a NaN bound, a horizon shorter than the stack's, masked entries;
  two marbles: the unconstrained plan and the box's active set, a singular R, a NaN offset,
  a warm start or none);
* an ensemble of MPC members (12: numba's compiled tick when it is installed), each with its
  own horizon, cost scale and current limit, gives each member's metrics and ``log.csv``
  bytes of its run alone on run_loop's path;
* a member whose plan fails on a tick falls back and its log says why, as alone.
"""

from __future__ import annotations

import numpy as np
import pytest

from sandbox import jit
from sandbox.control import mpc as mpc_mod
from sandbox.control.mpc import MPC, StackedMPC
from sandbox.ensemble import Ensemble, batching_note, stack_controllers
from sandbox.params import override
from sandbox.tasks import get
from sandbox.tasks.runner import jsonable, run_scenario

MACHINE = {"wall_s", "realtime_factor", "kernel"}
M = 16


def _members(n: int, duration_s: float):
    module = get("setup1")
    base = override(module.default_params(), {"task.duration_s": duration_s,
                                              "control.kind": "mpc"})
    ps = [override(base, {"sim.seed": s, "coil.max_current_a": 0.3 + 0.1 * s,
                          "control.mpc_horizon_steps": 8 + s % 3 * 4,
                          "control.mpc_x_scale_m": 5e-4 * (1 + 0.1 * (s % 2))})
          for s in range(n)]
    qs = [override(p, {"marble.volume_m3": 1.2e-8 * (1 + 0.05 * s)}) for s, p in enumerate(ps)]
    return module, ps, qs


def _kernel_args(lists: bool):
    """One tick's arguments for M entries of six model sets (horizons 8, 12 and 16 in a
    stack of 16, two cost scales) and random state, with edge cases mixed in."""
    module, ps, qs = _members(M, 1.0)
    ctls = [module.build(p).controller for p in ps]
    st = StackedMPC(ctls)
    pl = st._plans
    r = np.random.default_rng(7)
    N = pl.N
    xr = r.normal(0, 0.01, (M, N))
    ff = r.normal(0, 1e-7, (M, N))
    lo = -np.abs(r.normal(1e-7, 5e-8, (M, N)))
    hi = np.abs(r.normal(1e-7, 5e-8, (M, N)))
    lo[3], hi[3] = -1e-10, 1e-10  # the box pins every force
    lo[5, 2] = np.nan  # a NaN bound: lo <= hi fails (status 3)
    hi[6] = lo[6]  # zero-width box
    xe, ve, be = r.normal(0, 0.01, M), r.normal(0, 0.01, M), r.normal(0, 1e-8, M)
    active = r.random(M) > 0.15
    active[[3, 5, 6]] = True
    has_prev = r.random(M) > 0.3
    side = r.integers(-1, 2, (M, N))
    fprev = r.normal(0, 1e-7, (M, N))
    consts = [c.copy() for c in pl._const]
    state = [fprev, side, has_prev, np.zeros((M, N)), np.zeros((M, N)), np.zeros(M, bool)]
    out = [np.zeros(M), np.zeros(M, np.int64), np.zeros((M, 2))]
    scratch = [np.zeros(N), np.zeros(N), np.zeros(N), np.zeros(N), np.zeros(N, np.int64),
               np.zeros(N), np.zeros(N), np.zeros(N), np.zeros((N, N)),
               np.zeros(N, np.int64), np.zeros(N, np.int64)]
    args = [active, xe, ve, be, xr, ff, lo, hi, r.normal(0, 1e-7, M), *consts, *state, *out,
            *scratch]
    return [a.tolist() for a in args] if lists else args


def test_the_mpc_kernel_on_lists_is_the_kernel_on_arrays():
    a, b = _kernel_args(False), _kernel_args(True)
    mpc_mod._mpc_tick(*a)
    mpc_mod._mpc_tick(*b)
    for u, v in zip(a[:29], b[:29], strict=True):
        assert np.array_equal(np.asarray(u), np.asarray(v), equal_nan=True)
    status = a[27]
    assert status[5] == 3 and set(status.tolist()) >= {0, 3}  # the NaN bound fails alone
    assert np.all(np.abs(a[26][3]) <= 1e-10)  # the pinned plan sits in its box


@pytest.mark.skipif(jit._load() is None, reason=jit.status() or "numba missing")
def test_the_mpc_kernel_compiled_is_the_python_source():
    c = mpc_mod._MPC_TICK.compiled()
    assert c is not None
    a, b = _kernel_args(False), _kernel_args(False)
    mpc_mod._MPC_TICK.py(*a)
    c(*b)
    for u, v in zip(a, b, strict=True):
        assert np.array_equal(u, v, equal_nan=True) and u.dtype == v.dtype


def _alone(module, p, q, tmp_path, i):
    res = run_scenario(module, p, tmp_path / f"m{i}", plant=module.make_world(q), plots=False,
                       screenshots_s=(), lean=False)  # run_loop's path: the reference
    return {k: v for k, v in jsonable(res.metrics).items() if k not in MACHINE}


def test_mpc_members_are_their_runs_alone_bit_for_bit(tmp_path):
    module, ps, qs = _members(12, 1.5)
    ens = Ensemble(module, ps, qs, logs=True)
    assert ens.lean_refusal() == ""  # batched: MPC stacks (issue 25)
    assert isinstance(stack_controllers([sc.controller for sc in ens.scenarios]), StackedMPC)
    assert batching_note(module, ps[0]) == ""
    res = ens.run()
    for i in (0, 5, 11):
        got = {k: v for k, v in jsonable(res[i].metrics).items() if k not in MACHINE}
        assert got == _alone(module, ps[i], qs[i], tmp_path, i)
        ens.member_log(i, tmp_path / f"e{i}.csv")
        assert (tmp_path / f"e{i}.csv").read_bytes() == (tmp_path / f"m{i}" / "log.csv"
                                                         ).read_bytes()
    assert len({r.metrics["mae_mm"] for r in res}) == 12
    assert any(r.metrics["saturated_fraction"] > 0 for r in res)


def test_a_member_whose_plan_fails_falls_back_and_its_log_says_so(tmp_path, monkeypatch):
    """One member's plan meets a NaN force bound on ticks 10-12: it falls back (feed-forward +
    PD) with ``mpc_fallback:ValueError ...`` in its reason column, the others plan on; its
    log is the bytes of its run alone with the same failure."""
    module, ps, qs = _members(9, 0.6)
    real = mpc_mod._Plans._bounds

    def bounds(self, xp, active):
        lo, hi, bad = real(self, xp, active)
        t = getattr(self, "_ticks", 0)
        self._ticks = t + 1
        target = [i for i, c in enumerate(self.ctls) if c.N == 12 and c.xs == 5e-4]
        if 10 <= t <= 12:
            for i in target[:1] if self.M > 1 else range(self.M):
                lo[i, 0] = np.nan
        return lo, hi, bad

    monkeypatch.setattr(mpc_mod._Plans, "_bounds", bounds)
    ens = Ensemble(module, ps, qs, logs=True)
    res = ens.run()
    hz = [p.control.mpc_horizon_steps for p in ps]
    xs = [p.control.mpc_x_scale_m for p in ps]
    i = next(j for j in range(9) if hz[j] == 12 and xs[j] == 5e-4)
    ens.member_log(i, tmp_path / "e.csv")
    rows = (tmp_path / "e.csv").read_text().splitlines()
    fell = [r for r in rows if "mpc_fallback:ValueError box_qp: need lo <= hi" in r]
    assert len(fell) == 3
    other = next(j for j in range(9) if j != i)
    ens.member_log(other, tmp_path / "o.csv")
    assert "mpc_fallback" not in (tmp_path / "o.csv").read_text()
    got = {k: v for k, v in jsonable(res[i].metrics).items() if k not in MACHINE}
    assert got == _alone(module, ps[i], qs[i], tmp_path, i)
    assert (tmp_path / f"m{i}" / "log.csv").read_bytes() == (tmp_path / "e.csv").read_bytes()


def test_stack_takes_two_marble_mpc_with_two_entries_a_member_only():
    from sandbox.errors import ConfigError

    m = get("two-marbles")
    two = m.build(override(m.default_params(), {"control.kind": "mpc"})).controller
    one = get("setup1").build(override(get("setup1").default_params(),
                                       {"control.kind": "mpc"})).controller
    with pytest.raises(ConfigError, match="same number of marbles"):
        MPC.stack([two, one])
    assert stack_controllers([two]) is None  # (one entry a member: not two marbles)
    st = stack_controllers([two, two], 2)
    assert isinstance(st, StackedMPC) and st._plans.nm == 2 and st._plans.M == 2


M2 = 10  # two-marble members of the kernel's parity test


def _kernel2_args(lists: bool):
    """One tick's arguments of :func:`_mpc2_tick` for M2 two-marble members (horizons 6, 10
    and 14 in a stack of 14, two position scales) with random state and edge cases: members
    whose unconstrained plan leaves the box (a large reference), a singular R at one tick, a
    NaN offset (a non-finite plan), no warm start, masked members."""
    m = get("two-marbles")
    base = override(m.default_params(), {"control.kind": "mpc"})
    ctls = [m.build(override(base, {"control.mpc_horizon_steps": 6 + 4 * (s % 3),
                                    "control.mpc_x_scale_m": 5e-4 * (1 + 0.5 * (s % 2))})
                    ).controller for s in range(M2)]
    pl = StackedMPC(ctls)._plans
    r = np.random.default_rng(11)
    N, E = pl.N, 2 * M2
    x0 = np.array([0.03, -0.025] * M2)
    # the preview's layout as _references gives it (views of (E, N + 1): one compilation)
    xr = np.zeros((E, N + 1))[:, 1:]
    xr[:] = x0[:, None] + r.normal(0, 2e-3, (E, N))
    xr[[2, 3, 8, 9]] += r.normal(0, 0.02, (4, N))  # members 1 and 4: far off (the box)
    ff = np.zeros((E, N + 1))[:, :-1]
    ff[:] = r.normal(0, 1e-7, (E, N))
    rows = np.zeros((E, N, 2))
    for i, mp in enumerate(pl.maps):
        for k in range(N):
            rows[2 * i : 2 * i + 2, k] = mp.force_matrix(xr[2 * i : 2 * i + 2, k])[1]
    f0 = r.normal(0, 1e-9, (E, N)) * (r.random((E, 1)) > 0.5)
    rows[12, 3] = rows[13, 3]  # member 6: R singular at tick 3 (the active set)
    f0[14, 1] = np.nan  # member 7: a NaN offset
    xe, ve, be = x0 + r.normal(0, 1e-3, E), r.normal(0, 1e-3, E), r.normal(0, 1e-9, E)
    active = r.random(M2) > 0.2
    active[[1, 4, 6, 7]] = True
    has_prev = r.random(M2) > 0.4
    uprev = r.uniform(-1, 1, (M2, 2 * N))
    n2 = 2 * N
    state = [uprev, has_prev, np.zeros((E, N)), np.zeros((E, N)), np.zeros(M2, bool)]
    out = [np.zeros(E), np.zeros(M2, np.int64), np.zeros((M2, 2))]
    scratch = [np.zeros((2, N)), np.zeros((2, N)), np.zeros((2, N)), np.zeros(N), np.zeros(n2),
               np.zeros((n2, n2)), np.zeros(n2), np.zeros(n2), np.zeros(n2),
               np.zeros(n2, np.int64), np.zeros(n2), np.zeros(n2), np.zeros(n2),
               np.zeros((n2, n2)), np.zeros(n2, np.int64), np.zeros(n2, np.int64)]
    box = [np.array(pl.c_lo), np.array(pl.c_hi)]
    args = [active, xe, ve, be, xr, ff, f0, rows, *box, r.normal(0, 1e-7, E),
            *[c.copy() for c in pl._const], *state, *out, *scratch]
    return [a.tolist() for a in args] if lists else args


def test_the_two_marble_kernel_on_lists_is_the_kernel_on_arrays():
    a, b = _kernel2_args(False), _kernel2_args(True)
    mpc_mod._mpc2_tick(*a)
    mpc_mod._mpc2_tick(*b)
    for u, v in zip(a[:30], b[:30], strict=True):
        assert np.array_equal(np.asarray(u), np.asarray(v), equal_nan=True)
    status, act = a[28], a[0]
    # the unconstrained plan and the box's active set both taken; the NaN offset's plan is
    # not finite; the singular R goes to the active set
    assert status[7] == 4 and status[6] in (0, 1) and status[1] in (0, 1)
    assert -1 in status[act].tolist()
    lo, hi = a[8][1], a[9][1]
    assert lo <= a[22][1].min() and a[22][1].max() <= hi  # member 1's cosines in the box


@pytest.mark.skipif(jit._load() is None, reason=jit.status() or "numba missing")
def test_the_two_marble_kernel_compiled_is_the_python_source():
    c = mpc_mod._MPC2_TICK.compiled()
    assert c is not None
    a, b = _kernel2_args(False), _kernel2_args(False)
    mpc_mod._MPC2_TICK.py(*a)
    c(*b)
    for u, v in zip(a, b, strict=True):
        assert np.array_equal(u, v, equal_nan=True) and u.dtype == v.dtype
    assert len(c.signatures) == 1  # (one compilation: the ensemble's argument types)


def test_a_two_marble_member_whose_plan_fails_falls_back_and_its_log_says_so(
        tmp_path, monkeypatch):
    """A two-marble member's force matrices hold a NaN on ticks 4-6: its plan fails, it
    falls back (feed-forward + PD for both marbles) with ``mpc_fallback:...`` in its reason
    column; the other members plan on; its log is the bytes of its run alone with the same
    failure."""
    m = get("two-marbles")
    base = override(m.default_params(), {"task.duration_s": 0.4, "control.kind": "mpc"})
    ps = [override(base, {"sim.seed": s, "control.mpc_horizon_steps": 8 + 2 * s})
          for s in range(3)]
    real = mpc_mod._Plans._force_matrices

    def matrices(self, xp, active):
        f0, rows, bad = real(self, xp, active)
        t = self.__dict__["_ticks"] = self.__dict__.get("_ticks", 0) + 1
        target = [i for i, c in enumerate(self.ctls) if c.N == 10]
        if 4 <= t <= 6 and target:
            f0 = np.array(f0, float)
            f0[2 * target[0], 0] = np.nan
            f0 = f0 if self.numba else f0.tolist()
        return f0, rows, bad

    monkeypatch.setattr(mpc_mod._Plans, "_force_matrices", matrices)
    ens = Ensemble(m, ps, logs=True)
    assert ens.lean_refusal() == ""
    res = ens.run()
    ens.member_log(1, tmp_path / "e.csv")
    fell = [r for r in (tmp_path / "e.csv").read_text().splitlines() if "mpc_fallback:" in r]
    assert len(fell) == 3 and all("FloatingPointError non-finite plan" in r for r in fell)
    ens.member_log(0, tmp_path / "o.csv")
    assert "mpc_fallback" not in (tmp_path / "o.csv").read_text()
    got = {k: v for k, v in jsonable(res[1].metrics).items() if k not in MACHINE}
    assert got == _alone(m, ps[1], ps[1], tmp_path, 1)
    assert (tmp_path / "m1" / "log.csv").read_bytes() == (tmp_path / "e.csv").read_bytes()


def test_mpc_members_on_the_per_tick_path_are_their_runs_alone(tmp_path):
    """A coil DAC keeps an ensemble off the lean loop; its per-tick path stacks MPC too."""
    module, ps, qs = _members(4, 1.0)
    ps = [override(p, {"actuators.dac_bits": 8}) for p in ps]
    ens = Ensemble(module, ps)
    assert "DAC" in ens.lean_refusal()
    res = ens.run()
    for i in (1, 2):
        got = {k: v for k, v in jsonable(res[i].metrics).items() if k not in MACHINE}
        assert got == _alone(module, ps[i], ps[i], tmp_path, i)
