"""The one stage of the tiny DVC repo of tests/test_sweep.py: a schema-valid
data/block/metrics.json whose errors follow cluster_rbf.block.rbf (no simulation).

Error ~ 1/n_centers + |eps - 0.7|; eps > 5 fails the stage (a failed experiment).
"""

import json
import sys
from pathlib import Path

import yaml

rbf = yaml.safe_load(Path("params.yaml").read_text())["cluster_rbf"]["block"]["rbf"]
n, eps = int(rbf["n_centers"]), float(rbf["eps"])
if eps > 5:
    sys.exit(f"eps={eps} is too wide")


def interval(mean: float) -> dict:
    return {"mean": mean, "ci_low": 0.9 * mean, "ci_high": 1.1 * mean, "seed_low": mean,
            "seed_high": mean, "seed_std": 0.0, "n_drops": 5, "n_diverged": 0}


def model(role: str, n_lift: int, err: float) -> dict:
    return {
        "role": role, "description": role, "n_members": 1, "n_lift": n_lift,
        "parameter_count": n_lift * n_lift, "spectral_radius_members": [1.0],
        "model_fingerprint": f"{n_lift:016x}",
        "pose_nrmse": {"to_end": interval(err)}, "nrmse": {"to_end": interval(2 * err)},
        "pose_rmse": {"x": interval(10 * err)}, "pose_units": {"x": "mm"},
        "phases": {"sliding": {"nrmse": err, "n_samples": 10}}, "outcomes": {},
        "spectral_radius": 1.0, "n_eig_outside_unit_circle": 0,
    }


err = round(1.0 / n + abs(eps - 0.7), 6)
metrics = {
    "entry": "block", "system": "block", "n_val": 5, "n_steps": 10, "dt_model": 0.01,
    "confidence": 0.95, "horizons": ["to_end"], "pose_states": ["x"],
    "normalisation_std": [1.0, 1.0],
    "eval_end_steps": {"min": 10, "median": 10.0, "max": 10}, "left_domain": 0,
    "params_evaluate": {"confidence": 0.95, "horizons": [10], "n_boot": 2000},
    "models": {"dmd": model("yardstick", 3, 0.5), "rbf": model("koopman", n + 3, err)},
    "comparisons": {"to_end": [{
        "model_a": "dmd", "model_b": "rbf", "mean": 0.5 - err, "t_low": None, "t_high": None,
        "boot_low": None, "boot_high": None, "n_drops": 5, "seed_diffs": [0.5 - err],
        "separated": False, "verdict": "not separated", "confidence": 0.95}]},
}
Path("data/block").mkdir(parents=True, exist_ok=True)
Path("data/block/metrics.json").write_text(json.dumps(metrics, indent=1) + "\n")
