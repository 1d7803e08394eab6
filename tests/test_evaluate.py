"""The evaluate stage's summaries on an exact model: every error is zero."""

from __future__ import annotations

import csv
import io

import numpy as np

from koopcli.models.edmd import EdmdRbfModel
from koopcli.observables.rbf import RbfFeatures, StateScaling
from koopcli.params import EvaluateConfig
from koopcli.stages.evaluate import summarise


def test_exact_linear_model_has_zero_error() -> None:
    A = np.array([[0.98, 0.1], [-0.1, 0.98]])
    rng = np.random.default_rng(0)
    true = np.empty((5, 61, 2))
    true[:, 0] = rng.uniform(-1, 1, size=(5, 2))
    for t in range(60):
        true[:, t + 1] = true[:, t] @ A.T
    rbf = RbfFeatures(np.zeros((3, 2)), StateScaling(np.zeros(2), np.ones(2)), eps=1.0)
    K = np.zeros((5, 5))
    K[:2, :2] = A  # the state rows are the exact map; the RBF rows never feed back
    model = EdmdRbfModel(K, np.eye(2, 5), rbf)
    pred = model.rollout(true[:, 0], 60)
    np.testing.assert_allclose(pred, true, atol=1e-13)
    summary, table = summarise(
        pred, true, np.array([1.0, 2.0]), EvaluateConfig(horizons=(10, 60)), ["x", "v"]
    )
    for h in ("10", "60"):
        assert summary["horizons"][h]["nrmse"] < 1e-12
    rows = list(csv.DictReader(io.StringIO(table)))
    assert len(rows) == 61
    assert max(abs(float(r["nrmse_mean"])) for r in rows) < 1e-12
    assert max(abs(float(r["rmse_x"])) for r in rows) < 1e-12
