import numpy as np
import pytest

from reranker.calibration import fit_temperature, nll
from reranker.decision import calibrate
from reranker.scorer.evaluate import expected_calibration_error


def test_temperature_scaling_recovers_an_overconfident_model():
    """Labels drawn from p_true; the model reports sigmoid(3 * logit(p_true)): T should be ~3."""
    rng = np.random.default_rng(0)
    z = rng.normal(0, 1.5, 20000)
    p_true = 1 / (1 + np.exp(-z))
    y = (rng.random(z.size) < p_true).astype(int)
    p_model = 1 / (1 + np.exp(-3 * z))
    T = fit_temperature(y, p_model)
    assert T == pytest.approx(3.0, rel=0.08)
    assert nll(y, calibrate(p_model, T)) < nll(y, p_model)
    assert expected_calibration_error(y, calibrate(p_model, T)) < 0.5 * expected_calibration_error(y, p_model)
