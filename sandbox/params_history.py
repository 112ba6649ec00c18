"""What every parameter was, for every ``params.json`` format: the record an old file replays from.

A run's ``params.json`` holds every parameter its version had. A key added later is missing from
it, and must take the value that reproduces the behaviour from before the key existed (its
default when added, unless adding it changed the behaviour: then the old behaviour's value).
This module is that record, as data:

* :data:`FORMATS`: for each ``format`` (1, 2, 3), the commit of ``main`` that first wrote it,
  the last one that did (``None``: still written), and ``values``, every parameter that first
  writer had with its value there (``"*"``: every scenario; a scenario's name: that scenario's
  own values and its ``task.*`` keys). The identify scenario, born during format 1, counts from
  its own first writer (7241b2e). Each format is written as the one before, the keys of
  :data:`ADDED` its first writer had since, at their ``default``, and the values changed since
  (:func:`_next`).
* :data:`ADDED`: every key added since the first ``params.json`` (a90d028), with the params
  schema revision that added it (``schema``), the commit where it first appeared, ``default``
  (its default then), ``before`` (the value a file that lacks it takes) and why. A dict value
  maps scenario names to values (``task.*`` keys); a parameter's own value is never a dict.

:func:`record` joins the two: for a file of a given format (and, for files written since
``written_by`` exists, its schema revision), every current parameter and the value a file that
lacks it takes. ``tests/world/test_legacy_params.py`` fails when a parameter of the current tree
is missing from the record of any format: whoever adds a key adds a row to :data:`ADDED` (the
next ``schema`` number, ``before`` the value that keeps old runs as they were).

Generated from the git history (every commit's scenarios' default ``params.json``, dumped with
that commit's own code; ``tests/world/legacy/audit_history.py`` checks it again) and checked by
replaying recorded files of formats 1 (06fcf69 and 8184bb3) and 2 (478aed1) bit for bit
(``tests/world/legacy/``).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any


def _next(
    before: dict[str, dict[str, Any]], since: int, upto: int, changed: dict[str, dict[str, Any]],
    common: tuple = (),
) -> dict[str, dict[str, Any]]:
    """The next format's record: ``before`` with the keys of :data:`ADDED` of schema revisions
    ``since`` + 1 to ``upto`` at their ``default`` (a per-scenario default in its scenario's
    section), then ``changed`` (per section, values changed since they were added or written),
    and without the scenarios' own values of the keys ``common`` (now common, in ``"*"``), each
    section in key order."""
    new = {sec: dict(vals) for sec, vals in before.items()}
    for key, a in ADDED.items():
        if since < a["schema"] <= upto:
            default = a["default"]
            for sec, v in (default.items() if isinstance(default, dict) else [("*", default)]):
                new[sec][key] = v
    for sec, vals in changed.items():
        new[sec].update(vals)
    return {
        sec: dict(sorted((k, v) for k, v in vals.items() if sec == "*" or k not in common))
        for sec, vals in new.items()
    }


#: the own values of most scenarios in format 1: the PI gains per C and the needle's tip
_PI: dict[str, Any] = {
    "control.ki_per_c": -1.0,
    "control.kp_per_c": -2.0,
    "needle.tip_x_m": 0.05,
}

#: the own values of Setups 1, 2 and 3 in format 1 (the same sine)
_SINE: dict[str, Any] = {
    **_PI,
    "task.amplitude_m": 0.03,
    "task.duration_s": 50.0,
    "task.period_s": 50.0,
    "task.x0_m": 0.0,
}

#: format 1's first writer's values (every parameter it wrote)
_V1: dict[str, dict[str, Any]] = {
    "*": {
        "camera.fps": 30.0,
        "camera.latency_frames": 1,
        "camera.noise_std_m": 0.0002,
        "camera.pixel_size_m": 0.0001,
        "capillary.attach": True,
        "capillary.cutoff_m": 0.011,
        "capillary.enabled": True,
        "capillary.pull_off_n": 2e-07,
        "capillary.scale": 0.03,
        "channel.half_length_m": 0.09,
        "channel.surface_tension_n_m": 0.072,
        "channel.water_density_kg_m3": 998.0,
        "channel.width_m": 0.0036,
        "coil.fixed_current_a": 1.5,
        "coil.inductance_h": 0.01,
        "coil.k_t_per_a": 0.001817,
        "coil.loop_radius_m": 0.1,
        "coil.max_current_a": 2.0,
        "coil.model": "uniform",
        "coil.resistance_ohm": 2.0,
        "coil.slew_a_per_s": 20.0,
        "coil.turns": 202,
        "control.anti_windup": True,
        "control.feedforward": True,
        "control.integral_limit_n": 1e-06,
        "disturbance.correlation_s": 0.5,
        "disturbance.force_std_n": 0.0,
        "liquid.beta": 1.0,
        "liquid.contact_angle_deg": 150.0,
        "liquid.density_kg_m3": 998.0,
        "liquid.viscosity_pa_s": 0.001,
        "liquid.volume_m3": 1.4137166941154068e-08,
        "magnets.distance_m": 0.1,
        "magnets.housing_half_m": 0.01,
        "magnets.moment_a_m2": 3.25,
        "magnets.servo_hold_w": 0.05,
        "magnets.servo_move_j_per_deg": 0.0002,
        "magnets.servo_rate_deg_s": 300.0,
        "marble.beta": 1.0,
        "marble.chi": 1.5,
        "marble.contact_angle_deg": 150.0,
        "marble.demagnetisation": True,
        "marble.density_kg_m3": 1200.0,
        "marble.magnetisation": "linear",
        "marble.saturation_t": 0.011,
        "marble.viscosity_pa_s": 0.001,
        "marble.volume_m3": 1.4137166941154068e-08,
        "needle.length_m": 0.02,
        "needle.mode": "constant",
        "needle.penetration_n": 1e-06,
        "needle.rate_m3_s": 5e-10,
        "needle.tip_radius_m": 1.5e-05,
        "needle.washburn_radius_m": 0.0001,
        "needle.wetting_angle_deg": 20.0,
        "sim.dt_s": 0.0033333333333333335,
        "sim.marble_interaction": True,
        "sim.seed": 0,
    },
    "setup1": _SINE,
    "setup2": dict(_SINE),
    "setup3": dict(_SINE),
    "two-marbles": {
        "control.ki_per_c": -4.0,
        "control.kp_per_c": -8.0,
        "needle.tip_x_m": 0.05,
        "task.duration_s": 100.0,
    },
    "mixing-a": {
        **_PI,
        "task.amplitude_m": 0.003,
        "task.centre0_m": 0.0,
        "task.centre1_m": 0.02,
        "task.duration_s": 40.0,
        "task.move_s": 20.0,
        "task.period_s": 6.0,
        "task.x0_m": 0.0,
    },
    "mixing-b": {
        **_PI,
        "task.amplitude_m": 0.003,
        "task.centre0_m": 0.02,
        "task.centre1_m": -0.01,
        "task.duration_s": 50.0,
        "task.move_s": 30.0,
        "task.period_s": 5.0,
        "task.x0_m": 0.02,
    },
    "carry": {
        **_PI,
        "task.amplitude_m": 0.02,
        "task.dispense_s": 70.0,
        "task.dispensed_gap_m": 0.004,
        "task.duration_s": 90.0,
        "task.liquid_x_m": 0.023,
        "task.period_s": 80.0,
    },
    "extract": {
        **_PI,
        "task.approach_s": 20.0,
        "task.contact_tol_m": 0.0005,
        "task.duration_s": 90.0,
    },
    "identify": {
        "control.ki_per_c": -1.0,
        "control.kp_per_c": -2.0,
        "magnets.diameter_m": 0.02,
        "magnets.length_m": 0.01,
        "magnets.model": "dipole",
        "needle.tip_x_m": 0.04,
        "sim.interaction_cutoff_m": 0.2,
        "task.amp1_m": 0.012,
        "task.amp2_m": 0.004,
        "task.amp3_m": 0.0015,
        "task.amp4_m": 0.0006,
        "task.center_m": 0.0,
        "task.duration_s": 60.0,
        "task.period1_s": 30.0,
        "task.period2_s": 8.0,
        "task.period3_s": 3.0,
        "task.period4_s": 1.5,
        "task.ramp_s": 4.0,
        "task.scale": 1.0,
        "task.setup": 1,
    },
    # issue 29: born in format 3 (no older file has it); its own keys at
    # their defaults, so every format has a record of them
    "three-marbles": {
        "control.ki_per_c": -2.0,
        "control.kp_per_c": -5.0,
        "needle.tip_x_m": 0.04,
        "task.amplitude_m": 0.01,
        "task.duration_s": 60.0,
        "task.layout": "three-marbles",
        "task.spacing_m": 0.04,
    },
}


_KEPT = "its default when added reproduced the old behaviour"


def _kept(
    schema: int, commit: str, values: dict[str, Any], why: str = _KEPT
) -> dict[str, dict[str, Any]]:
    """The :data:`ADDED` rows of keys added at ``commit`` (schema revision ``schema``) whose
    default then reproduced the old behaviour (or, ``why``, that older files cannot tell):
    ``before`` is ``default``, each key's value in ``values``."""
    return {k: {"schema": schema, "commit": commit, "before": v, "default": v, "why": why}
            for k, v in values.items()}


#: Every key added since the first ``params.json`` writer (a90d028), in schema order.
ADDED: dict[str, dict[str, Any]] = {
    **_kept(1, "ef0863963ac49593cf9e7b378f58208c6aa66785", {
        "sim.interaction_cutoff_m": 0.2,
    }),
    **_kept(2, "c4cb93fe1222d605e848f23f62dcf1f8a18f3ce2", {
        "magnets.diameter_m": 0.02,
        "magnets.length_m": 0.01,
        "magnets.model": "dipole",
    }),
    **_kept(3, "5f18b0ac80f30aa9debb64cab41acbd7b8bccb47", {
        "actuators.dac_bits": 0,
        "actuators.drive": "servo",
        "actuators.driver_mode": "current",
        "actuators.noise_std_a": 0.0,
        "actuators.ripple_a": 0.0,
        "actuators.ripple_hz": 100.0,
        "actuators.servo_backlash_deg": 0.0,
        "actuators.servo_deadband_deg": 0.0,
        "actuators.servo_resolution_deg": 0.0,
        "actuators.stepper_microsteps": 16,
        "actuators.stepper_steps_per_rev": 200,
        "actuators.tempco_per_k": 0.00393,
        "actuators.thermal": False,
        "actuators.thermal_resistance_k_per_w": 2.0,
        "actuators.thermal_time_constant_s": 600.0,
        "drag.law": "stokes",
        "flow.correlation_length_m": 0.02,
        "flow.correlation_s": 2.0,
        "flow.modes": 32,
        "flow.speed_std_m_s": 0.0,
    }),
    "needle.finite_capacity": {
        "schema": 3,
        "commit": "5f18b0ac80f30aa9debb64cab41acbd7b8bccb47",
        "before": False,
        "default": False,
        "why": "off when added (5f18b0a), on since 63aa444: before it the "
        "needle took up the whole core (the extract ran 1,455 ticks, "
        "not 653)",
    },
    **_kept(3, "5f18b0ac80f30aa9debb64cab41acbd7b8bccb47", {
        "needle.prefill_m3": 0.0,
        "placement.channel_angle_deg": 0.0,
        "placement.magnet_offset_x_m": 0.0,
        "placement.magnet_offset_y_m": 0.0,
        "placement.magnet_tilt_deg": 0.0,
        "walls.contact_angle_deg": 70.0,
        "walls.cutoff_m": 0.011,
        "walls.enabled": False,
        "walls.image": True,
        "walls.scale": 1.0,
    }),
    **_kept(4, "28274b4db30841796a28d53aafb0f191fa533ca7", {
        "camera.drop_prob": 0.0,
        "camera.exposure_s": 0.0,
        "camera.image_height_px": 128,
        "camera.image_noise_std": 3.0,
        "camera.image_width_px": 1024,
        "camera.jitter_std_s": 0.0,
        "camera.model": "ideal",
        "camera.optics_blur_px": 0.8,
    }),
    **_kept(5, "e79f2c1d5b10ca233c1e88969346bac38c28e07e", {
        "needle.pump_pressure_pa": 1000.0,
    }),
    **_kept(6, "a3f1e9293579cc5c1205fc08f4bb8fa7bf969623", {
        "control.kd_per_c": -1.0,
        "control.kind": "pi_ff",
        "control.lqi_f_max_n": 1e-07,
        "control.lqi_int_max_m_s": 0.0002,
        "control.lqi_v_max_m_s": 0.002,
        "control.lqi_x_max_m": 0.0002,
        "control.map": "paper",
        "control.mpc_df_scale_n": 1e-07,
        "control.mpc_f_scale_n": 3e-07,
        "control.mpc_horizon_steps": 15,
        "control.mpc_x_scale_m": 0.0002,
        "control.smc_boundary_m_s": 0.001,
        "control.smc_gain_n": 2e-07,
        "control.smc_lambda_per_s": 2.0,
        "observer.bias": True,
        "observer.bias_rate_n_sqrt_s": 5e-08,
        "observer.force_std_n": 3e-08,
        "observer.kind": "auto",
        "observer.velocity_filter_s": 0.1,
    }),
    "capillary.pull_off_model": {
        "schema": 7,
        "commit": "63aa4447356c808d0a396e2c2d87393c64de5bef",
        "before": "fixed",
        "default": "contact",
        "why": "bonds broke at capillary.pull_off_n before the contact law (63aa444)",
    },
    **_kept(7, "63aa4447356c808d0a396e2c2d87393c64de5bef", {
        "task.dispense_x_m": {'carry': -0.03},
    }),
    "task.move_to_dispense": {
        "schema": 7,
        "commit": "63aa4447356c808d0a396e2c2d87393c64de5bef",
        "before": {"carry": False},
        "default": {"carry": True},
        "why": "the carry dispensed where the pair was (63aa444)",
    },
    **_kept(8, "39105051b2bdfeeb8647881bb99bc97d26859aed", {
        "field_table.half_length_m": 0.09,
        "field_table.half_width_m": 0.0018,
    }),
    "field_table.mode": {
        "schema": 8,
        "commit": "39105051b2bdfeeb8647881bb99bc97d26859aed",
        "before": "direct",
        "default": "tabulated",
        "why": "the fields were evaluated directly before the tables (3910505)",
    },
    **_kept(8, "39105051b2bdfeeb8647881bb99bc97d26859aed", {
        "field_table.step_rel": 0.01,
    }),
    "capillary.bond_filter_s": {
        "schema": 9,
        "commit": "23d525c2086db7ab3d25ca23749c570681dbbd58",
        "before": 0.2,
        "default": 0.01,
        "why": "the bond tension shared the needle's 0.2 s filter (23d525c)",
    },
    "task.settle_s": {
        "schema": 9,
        "commit": "23d525c2086db7ab3d25ca23749c570681dbbd58",
        "before": {"carry": 0.0},
        "default": {"carry": 5.0},
        "why": "the carry stopped once the pair was 4 mm apart (23d525c)",
    },
    "needle.penetration_model": {
        "schema": 10,
        "commit": "13959bffd510625a8e11f0f98b558c38538ed347",
        "before": "fixed",
        "default": "laplace",
        "why": "the shell broke at needle.penetration_n before the derived Laplace threshold "
        "(13959bf, issue 27)",
    },
    **_kept(10, "13959bffd510625a8e11f0f98b558c38538ed347", {
        "needle.pull_length_m": 6e-3,
        "needle.capillary_od_m": 1.6e-3,
        "needle.capillary_id_m": 0.86e-3,
        "needle.liquid_viscosity_pa_s": 5e-3,
        "needle.liquid_surface_tension_n_m": 0.072,
    }, why="acts only in needle.mode pipette, which older files cannot name"),
    "control.anti_windup_rounding": {
        "schema": 11,
        "commit": "85776bb9f7f19f47f89be5bded4b41ffe2e7de87",
        "before": True,
        "default": False,
        # recorded after the fact: files written from schema 2 on (after 85776bb) lack the key
        # too, and ran with False
        "until_schema": 2,
        "why": "85776bb made the anti-windup ignore rounding-level differences without a key; "
        "files from before it lack the key, later ones replay with False",
    },
}

#: The params schema revision this version writes (``written_by.schema`` in ``params.json``): the
#: newest ``schema`` in :data:`ADDED`. Adding a parameter adds a row with the next number.
PARAMS_SCHEMA: int = max(a["schema"] for a in ADDED.values())


#: format 2's first writer's values: format 1's, the keys of :data:`ADDED` of schema revisions
#: 1 to 6 (its writer's) at their defaults and these values changed since, and the keys
#: :data:`_COMMON_2` common to every scenario
_CHANGED_2: dict[str, dict[str, Any]] = {
    "*": {
        "control.lqi_int_max_m_s": 0.002,
        "control.lqi_v_max_m_s": 0.005,
        "control.lqi_x_max_m": 0.001,
        "control.mpc_df_scale_n": 3e-08,
        "control.mpc_x_scale_m": 0.0005,
        "needle.tip_x_m": 0.04,
    },
    "two-marbles": {
        "control.ki_per_c": -2.0,
        "control.kp_per_c": -5.0,
    },
    "carry": {
        "task.liquid_x_m": 0.028,
    },
}
_COMMON_2 = ("magnets.diameter_m", "magnets.length_m", "magnets.model", "needle.tip_x_m",
             "sim.interaction_cutoff_m")
_V2 = _next(_V1, 0, 6, _CHANGED_2, _COMMON_2)


#: format 3's first writer's: format 2's values, the keys of :data:`ADDED` of schema revisions
#: 7 to 9 at their defaults and these values changed since
_CHANGED_3: dict[str, dict[str, Any]] = {
    "*": {
        "capillary.cutoff_m": 0.016,
        "capillary.pull_off_n": 0.0,
        "capillary.scale": 1.0,
        "coil.loop_radius_m": 0.5,
        "coil.turns": 1010,
        "marble.magnetisation": "langevin",
        "needle.finite_capacity": True,
    },
    "carry": {
        "task.duration_s": 110.0,
        "task.liquid_x_m": 0.034,
        "task.settle_s": 20.0,
    },
}

#: ``format`` -> its first writer, last writer and the values its first writer wrote.
FORMATS: dict[int, dict[str, Any]] = {
    1: {
        "first_writer": "a90d0281283afa38a4259ab7e6831a4b371e560c",
        "last_writer": "06fcf699295c111e202bddb2e281bf928a8fabf0",
        "values": _V1,
    },
    2: {
        "first_writer": "69e832c9f979fa0e389e2e792b47e1f33a3c159c",
        "last_writer": "38c03a41f46556c585a04008542c926322a49e98",
        "values": _V2,
    },
    3: {
        "first_writer": "71af4988274924fa7c1facecdf5a6e93dba542f1",
        "last_writer": None,
        "values": _next(_V2, 6, 9, _CHANGED_3),
    },
}

def _for_scenario(value: Any, scenario: str | None) -> tuple[bool, Any]:
    """``value`` as ``scenario`` has it: (False, None) if a per-scenario value lacks it."""
    if isinstance(value, dict):
        return (scenario in value, value.get(scenario)) if scenario else (False, None)
    return True, value


def record(
    fmt: int, scenario: str | None, schema: int | None = None, present: Iterable[str] = ()
) -> dict[str, Any]:
    """Every parameter a ``params.json`` of ``fmt`` may lack, and the value it then takes.

    Parameters
    ----------
    fmt
        The file's ``format`` (1 .. current).
    scenario
        The file's ``scenario`` (its ``task.*`` keys and own values); None: the common ones.
    schema
        The file's ``written_by.schema``, if it has one: the writer had every key of
        :data:`ADDED` up to that revision, so only later keys are filled (with ``before``).
        Without it, every key takes its value in the format's record: the first writer's value
        for keys that writer had, ``before`` for keys added since.
    present
        The keys the file has. A row recorded after the fact (``until_schema``: a behaviour
        changed without a key, and the key came later) takes ``before`` only for a writer
        older than that revision: the file's ``schema``, or without one the newest revision
        among the keys it has.
    """
    have = set(present)
    seen = schema if schema is not None else max(
        (a["schema"] for k, a in ADDED.items() if k in have and "until_schema" not in a),
        default=0,
    )

    def value(a: dict[str, Any]) -> Any:
        return a["default"] if seen >= a.get("until_schema", PARAMS_SCHEMA + 1) else a["before"]

    if schema is not None:
        out = {}
        for key, a in ADDED.items():
            if a["schema"] > schema:
                ok, v = _for_scenario(value(a), scenario)
                if ok:
                    out[key] = v
        return out
    values = FORMATS[fmt]["values"]
    out = dict(values["*"])
    if scenario:
        out.update(values.get(scenario, {}))
    for key, a in ADDED.items():
        if key not in out:
            ok, v = _for_scenario(value(a), scenario)
            if ok:
                out[key] = v
    return out
