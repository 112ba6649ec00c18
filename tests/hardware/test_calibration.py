"""Coil calibration: fit_coil and load_coil_csv."""

from __future__ import annotations

import numpy as np
import pytest

from hardware.calibration import CoilFit, fit_coil, load_coil_csv
from sandbox.errors import ConfigError, ParameterError

K_PAPER_T_PER_A = 1.817e-3  # the paper's Eq 13


def _r2(y: np.ndarray, y_fit: np.ndarray) -> float:
    return 1.0 - np.sum((y - y_fit) ** 2) / np.sum((y - y.mean()) ** 2)


def test_exact_line_through_origin_recovers_k_and_r2_one():
    i = np.linspace(-1.0, 1.2, 12)
    fit = fit_coil(i, K_PAPER_T_PER_A * i)
    assert isinstance(fit, CoilFit)
    assert fit.k_t_per_a == pytest.approx(K_PAPER_T_PER_A, rel=1e-12)
    assert fit.offset_t == 0.0
    assert fit.r2 == pytest.approx(1.0, abs=1e-12)
    assert fit.n == 12 and fit.through_origin
    assert fit.rms_t == pytest.approx(0.0, abs=1e-15)


def test_exact_line_with_offset():
    i = np.linspace(-1.0, 1.2, 9)
    fit = fit_coil(i, 2e-3 * i + 0.1e-3, through_origin=False)
    assert fit.k_t_per_a == pytest.approx(2e-3, rel=1e-12)
    assert fit.offset_t == pytest.approx(0.1e-3, rel=1e-9)
    assert fit.r2 == pytest.approx(1.0, abs=1e-12)


def test_noisy_offset_fit_matches_polyfit():
    rng = np.random.default_rng(7)
    i = rng.uniform(-1.0, 1.2, 40)
    b = K_PAPER_T_PER_A * i + 0.05e-3 + rng.normal(0.0, 0.2e-3, i.size)
    fit = fit_coil(i, b, through_origin=False)
    k_ref, b0_ref = np.polyfit(i, b, 1)
    assert fit.k_t_per_a == pytest.approx(k_ref, rel=1e-10)
    assert fit.offset_t == pytest.approx(b0_ref, rel=1e-8, abs=1e-15)
    assert fit.r2 == pytest.approx(_r2(b, np.polyval([k_ref, b0_ref], i)), rel=1e-10)
    assert 0.5 < fit.r2 < 1.0


def test_noisy_fit_through_origin_matches_lstsq():
    rng = np.random.default_rng(8)
    i = rng.uniform(-1.0, 1.2, 40)
    b = K_PAPER_T_PER_A * i + rng.normal(0.0, 0.2e-3, i.size)
    fit = fit_coil(i, b)
    (k_ref,), *_ = np.linalg.lstsq(i[:, None], b, rcond=None)
    assert fit.k_t_per_a == pytest.approx(k_ref, rel=1e-12)
    assert fit.r2 == pytest.approx(_r2(b, k_ref * i), rel=1e-10)
    # centred R^2 of the origin fit is never above that of the free fit
    assert fit.r2 <= fit_coil(i, b, through_origin=False).r2 + 1e-15


def test_field_and_current_are_inverse():
    fit = fit_coil([0.5, 1.0], [1e-3, 2e-3], through_origin=False)
    assert fit.current_a(fit.field_t(0.37)) == pytest.approx(0.37)
    assert fit.field_t(1.5) == pytest.approx(3e-3)


@pytest.mark.parametrize(
    ("current", "field", "kw"),
    [
        ([1.0, 2.0], [1.0], {}),
        ([0.0, 0.0], [1.0, 2.0], {}),
        ([1.0, 1.0], [1.0, 2.0], {"through_origin": False}),
        ([1.0, np.nan], [1.0, 2.0], {}),
    ],
)
def test_bad_inputs_raise_parameter_error(current, field, kw):
    with pytest.raises(ParameterError) as err:
        fit_coil(current, field, **kw)
    assert "\n" not in str(err.value)


def test_load_csv_in_tesla(tmp_path):
    p = tmp_path / "coil.csv"
    p.write_text("# Hall probe, 2024\ncurrent_a,field_t\n-1.0,-0.0018\n\n0.5,0.0009\n")
    i, b = load_coil_csv(p)
    np.testing.assert_array_equal(i, [-1.0, 0.5])
    np.testing.assert_array_equal(b, [-0.0018, 0.0009])


def test_load_csv_in_millitesla_is_converted(tmp_path):
    p = tmp_path / "coil.csv"
    p.write_text("current_a, field_mT\n1.0, 1.817\n2.0, 3.634\n")
    i, b = load_coil_csv(p)
    np.testing.assert_allclose(b, [1.817e-3, 3.634e-3], rtol=1e-12)
    assert fit_coil(i, b).k_t_per_a == pytest.approx(K_PAPER_T_PER_A, rel=1e-12)


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("amps,tesla\n1,2\n", "line 1"),
        ("current_a,field_t\n1.0,0.001\n2.0,abc\n", "line 3"),
        ("current_a,field_t\n1.0,0.001,7\n", "line 2"),
        ("current_a,field_t\n1.0,nan\n", "line 2"),
        ("current_a,field_t\n", "no data"),
        ("", "empty"),
    ],
)
def test_bad_csv_raises_config_error_naming_the_line(tmp_path, text, fragment):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_coil_csv(p)
    msg = str(err.value)
    assert fragment in msg and "bad.csv" in msg and "\n" not in msg


def test_missing_csv_raises_config_error(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_coil_csv(tmp_path / "none.csv")
