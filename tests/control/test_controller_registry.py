"""The Controller protocol, the registry, control.kind and user classes by dotted path."""

import textwrap

import numpy as np
import pytest

from sandbox.cli import main
from sandbox.control.controller import (
    CONTROLLERS,
    Controller,
    PIFeedForward,
    build_controller,
    gains_from_params,
)
from sandbox.errors import ParameterError
from sandbox.params import default_params, override

GOOD = """
import numpy as np

class Bang:
    '''Pushes towards the set-point with a fixed force (meets the protocol).'''

    def __init__(self, params, n, actuation_map, trajectories):
        self.n = n
        self.calls = 0

    def reset(self):
        self.calls = 0

    def update(self, t_s, x_m, x_d_m, v_d_m_s, a_d_m_s2):
        self.calls += 1
        return -1e-7 * np.sign(np.asarray(x_m) - np.asarray(x_d_m))

    def saturation(self, desired_n, achieved_n, saturated=True):
        pass

class NoSaturation:
    def reset(self):
        pass

    def update(self, t_s, x_m, x_d_m, v_d_m_s, a_d_m_s2):
        return np.zeros(1)
"""


@pytest.fixture
def user_module(tmp_path, monkeypatch):
    (tmp_path / "my_ctl_mod.py").write_text(textwrap.dedent(GOOD))
    monkeypatch.syspath_prepend(str(tmp_path))
    return "my_ctl_mod"


def test_default_is_the_paper_controller():
    p = default_params()
    c = build_controller(p, 2)
    ref = gains_from_params(p, 2)
    assert type(c) is PIFeedForward
    assert np.array_equal(c.kp, ref.kp) and np.array_equal(c.ki, ref.ki)
    assert isinstance(c, Controller)


@pytest.mark.parametrize("kind", sorted(CONTROLLERS))
def test_every_kind_meets_the_protocol_and_pushes_towards_the_setpoint(kind):
    from sandbox.magnetics.actuation import build_actuation_map
    from sandbox.tasks.setup1 import default_params as dp

    p = override(dp(), {"control.kind": kind})
    amap = build_actuation_map(p, 1)
    from sandbox.control.trajectories import Sine

    c = build_controller(p, 1, actuation_map=amap, trajectories=[Sine(0.0, 50.0)])
    assert isinstance(c, Controller)
    out = c.update(0.0, [0.005], [0.0], [0.0], [0.0])
    f = np.asarray(getattr(out, "force_n", out))
    assert f.shape == (1,) and f[0] < 0  # right of x_d: push left (e = x - x_d)


def test_bad_kind_is_a_one_line_error(capsys):
    with pytest.raises(ParameterError, match="control.kind"):
        override(default_params(), {"control.kind": "fuzzy"})
    assert main(["run", "setup1", "--set", "control.kind=fuzzy", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "control.kind" in err[0] and "lqi" in err[0]


def test_user_class_by_dotted_path(user_module, tmp_path):
    out = tmp_path / "run"
    assert main(["run", "setup1", "--set", f"control.kind={user_module}:Bang", "--duration",
                 "1", "--out", str(out), "--quiet", "--no-plots", "--screenshots", ""]) == 0
    assert (out / "log.csv").is_file()


def test_user_class_not_meeting_the_protocol_exits_2(user_module, capsys, tmp_path):
    rc = main(["run", "setup1", "--set", f"control.kind={user_module}:NoSaturation",
               "--duration", "1", "--out", str(tmp_path / "r"), "--quiet"])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "saturation" in err[0] and "protocol" in err[0]
    rc = main(["run", "setup1", "--set", "control.kind=no_such_mod_xyz:C", "--duration", "1",
               "--out", str(tmp_path / "r2"), "--quiet"])
    assert rc == 2


def test_explicit_pi_ff_is_bit_identical_to_the_default(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    base = ["--duration", "3", "--quiet", "--no-plots", "--screenshots", ""]
    assert main(["run", "setup2", "--out", str(a), *base]) == 0
    assert main(["run", "setup2", "--out", str(b), "--set", "control.kind=pi_ff",
                 "--set", "observer.kind=none", *base]) == 0
    assert (a / "log.csv").read_bytes() == (b / "log.csv").read_bytes()


def test_force_request_note_reaches_the_log():
    from sandbox.control.controller import ForceRequest
    from sandbox.control.loop import run_loop
    from sandbox.control.trajectories import Sine
    from sandbox.magnetics.actuation import build_actuation_map
    from sandbox.tasks import setup1

    p = setup1.default_params()

    class Noted:
        def reset(self):
            pass

        def update(self, t_s, x_m, x_d_m, v_d_m_s, a_d_m_s2):
            return ForceRequest(np.zeros(1), "fallback:test")

        def saturation(self, desired_n, achieved_n, saturated=True):
            pass

    res = run_loop(setup1.make_world(p), Noted(), build_actuation_map(p, 1), [Sine(0.0, 1.0)],
                   duration_s=0.1, period_s=1 / 30)
    assert all("fallback:test" in r["reason"] for r in res.rows)


@pytest.mark.parametrize("kind", ["lqi", "mpc"])
def test_every_scenario_runs_with_the_new_controllers(kind, tmp_path):
    import json

    from sandbox.tasks import SCENARIOS

    for name in SCENARIOS:
        out = tmp_path / name
        rc = main(["run", name, "--set", f"control.kind={kind}", "--set", "control.map=axis",
                   "--duration", "1.0", "--out", str(out), "--quiet", "--no-plots",
                   "--screenshots", ""])
        if kind == "mpc" and name == "three-marbles":  # mpc plans for one or two marbles
            assert rc == 2, name
            continue
        assert rc == 0, name
        m = json.loads((out / "metrics.json").read_text())
        assert m["mae_mm"] is not None and m["mae_mm"] < 5.0, name
