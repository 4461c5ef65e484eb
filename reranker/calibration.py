"""Temperature scaling of the scorer on the validation split (Guo et al., 2017).

With the 2-way softmax's logit difference ``z = logit(p)``, the calibrated probability is
``p_T = sigmoid(z / T)``; ``T`` minimises the negative log-likelihood of the validation labels
(1-D, convex in 1/T; solved by bounded scalar minimisation over log T). ``T`` is stored in the checkpoint's
metadata (covered by its digest) and in
``<checkpoint>/calibration.json``, with the expected calibration error (ECE, 15 bins) before and
after, on the validation split and, when given, the test split. ``Reranker.from_pretrained``
reads and validates it (``checkpoint.read_calibration``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.optimize import minimize_scalar

from reranker.decision import calibrate

LOG_T_BOUNDS = (-3.0, 3.0)  # T in [0.05, 20]


def nll(labels: np.ndarray, probs: np.ndarray) -> float:
    p = np.clip(probs, 1e-12, 1 - 1e-12)
    return float(-np.mean(labels * np.log(p) + (1 - labels) * np.log(1 - p)))


def fit_temperature(labels: np.ndarray, probs: np.ndarray) -> float:
    """``argmin_T NLL(labels, sigmoid(logit(probs) / T))``."""
    labels = np.asarray(labels, dtype=np.float64)
    res = minimize_scalar(lambda lt: nll(labels, calibrate(probs, float(np.exp(lt)))), bounds=LOG_T_BOUNDS,
                          method="bounded")
    return float(np.exp(res.x))


def calibrate_checkpoint(checkpoint: str | Path, val_ds, test_ds=None) -> dict:
    """Fit T on ``val_ds``, store it with the weights (metadata and calibration.json), return the report."""
    # the scorer (torch) is imported on use: fitting a temperature needs none
    from reranker.scorer.evaluate import expected_calibration_error, predict
    from reranker.scorer.model import PMAPScorer

    scorer = PMAPScorer.from_checkpoint(checkpoint)

    def probs_labels(ds):
        p, y, _ = predict(scorer.model, ds, scorer.extractor, image_size=scorer.image_size, device=scorer.device)
        return p, y

    p_val, y_val = probs_labels(val_ds)
    T = fit_temperature(y_val, p_val)
    report = {"temperature": T, "method": "temperature scaling, NLL on the validation split",
              "val": {"n": int(len(y_val)), "ece_before": expected_calibration_error(y_val, p_val),
                      "ece_after": expected_calibration_error(y_val, calibrate(p_val, T)),
                      "nll_before": nll(y_val, p_val), "nll_after": nll(y_val, calibrate(p_val, T))}}
    if test_ds is not None:
        p_te, y_te = probs_labels(test_ds)
        report["test"] = {"n": int(len(y_te)), "ece_before": expected_calibration_error(y_te, p_te),
                          "ece_after": expected_calibration_error(y_te, calibrate(p_te, T))}
    from reranker.scorer.checkpoint import embed_calibration

    embed_calibration(checkpoint, report)
    return report
