"""Bad input raises ParameterError with one-line messages naming the parameter."""

from __future__ import annotations

import pytest
from _world_helpers import quiet

from sandbox.errors import ParameterError
from sandbox.world import World


def _check(exc, name):
    msg = str(exc.value)
    assert name in msg and "\n" not in msg


def test_overlapping_marbles():
    w = World(quiet())
    w.add_ferrofluid_marble(0.0)
    with pytest.raises(ParameterError) as e:
        w.add_liquid_marble(0.002)
    _check(e, "x_m")


@pytest.mark.parametrize("x, y, name", [(0.0, 0.001, "y_m"), (0.089, 0.0, "x_m"),
                                        (float("nan"), 0.0, "x_m")])
def test_outside_channel(x, y, name):
    w = World(quiet())
    with pytest.raises(ParameterError) as e:
        w.add_ferrofluid_marble(x, y)
    _check(e, name)


def test_needle_inside_marble():
    p = quiet()
    w = World(p)
    w.add_ferrofluid_marble(p.needle.tip_x_m + 0.5e-3)
    with pytest.raises(ParameterError) as e:
        w.add_needle()
    _check(e, "needle.tip_x_m")
    w2 = World(p)
    w2.add_needle()
    with pytest.raises(ParameterError) as e:
        w2.add_liquid_marble(p.needle.tip_x_m + 0.005)
    _check(e, "x_m")


def test_dt_bounds():
    with pytest.raises(ParameterError) as e:
        World(quiet(**{"sim.dt_s": 0.02}))
    _check(e, "sim.dt_s")
    w = World(quiet())
    w.add_ferrofluid_marble(0.0)
    for bad in (-1e-3, 0.0, 0.05, float("inf")):
        with pytest.raises(ParameterError) as e:
            w.step(bad)
        _check(e, "sim.dt_s")
    # a large beta makes m/c small: the default step is then too long for contacts
    with pytest.raises(ParameterError) as e:
        w.add_ferrofluid_marble(0.02, beta=200.0)
    _check(e, "sim.dt_s")


def test_bad_overrides_and_ids():
    w = World(quiet())
    with pytest.raises(ParameterError) as e:
        w.add_ferrofluid_marble(0.0, chi=-1.0)
    _check(e, "marble.chi")
    with pytest.raises(ParameterError) as e:
        w.add_ferrofluid_marble(0.0, volum_m3=1e-9)
    _check(e, "marble.volum_m3")
    with pytest.raises(ParameterError) as e:
        w.add_ferrofluid_marble(0.0, volume_m3=5e-7)  # too wide for the channel
    _check(e, "marble.volume_m3")
    with pytest.raises(ParameterError) as e:
        w.set_external_force(3, 1e-7)
    _check(e, "marble_id")
    w.advance_to(0.1)
    with pytest.raises(ParameterError) as e:
        w.advance_to(0.05)
    _check(e, "t_s")


@pytest.mark.parametrize("key, name", [("beta", "marble.beta"), ("volume_m3", "marble.volume_m3"),
                                       ("viscosity_pa_s", "marble.viscosity_pa_s")])
def test_a_value_in_range_whose_drag_or_mass_underflows_is_named(key, name):
    # 5e-324 passes the (0, ...] range check, but 6 pi beta R mu or the mass is then 0.0 and the
    # time-step bound m / c divided by zero (a traceback before)
    w = World(quiet())
    with pytest.raises(ParameterError) as e:
        w.add_ferrofluid_marble(0.0, **{key: 5e-324})
    _check(e, name)
    assert "too small" in str(e.value)
