"""MuJoCo's peg against koop's peg: the same drops, the same outcome rule (issue 19).

Plain script: ``python benchmarks/bench_mujoco_agreement.py --n-drops 40 --seed 0``.
Run from the repository root (it reads ``params.yaml``). Prints a Markdown report.

The drops are koop's own initial states (``Peg.sample_initial_states`` at
``simulate.peg`` of ``params.yaml``: the paper's regime, a bottom corner 2-20 mm above a
chamfer at 10-90% of its width from C, tilt within +-3 deg, at rest). Both frames put the
origin on the hole axis at the top surface (the shipped MJCF's top boxes end at z = 0, its
walls at x = +-10.5 mm, and the peg body sits at the origin at ``qpos = 0``), so the offset
is zero: MuJoCo's ``(x, z)`` is koop's ``(x, y)``. The tilt changes sign: MuJoCo's hinge
turns about +y, which tips the peg's axis towards +x (clockwise seen with x right and z
up), koop's ``theta`` is counter-clockwise. Mass (0.1 kg), inertia about the centre
(3.33e-5 kg m^2), friction (0.4) and the hole are the same; koop's edges A and C are rounded
(1 mm), the MJCF's are sharp, and the contact laws differ (koop: Kelvin-Voigt spring-damper,
k = 1e6 N/m, c = 200 N s/m, with tanh-regularised Coulomb friction; MuJoCo: its soft
complementarity contact, solref 4 ms / damping ratio 1, pyramidal friction cones).

Each drop runs ``--duration`` s in both, sampled on one grid of MuJoCo's step (0.5 ms):
koop's peg at ``simulate.peg``'s physics and tolerances, MuJoCo with the shipped scene.
MuJoCo's trajectory is mapped to koop's coordinates and both are classified by koop's rule
(``koopcli.systems.peg.task``: the task window of each trajectory, ending 5 ms after its
own first two-point contact or cut where its tilt passes 20 deg, then the band-tolerant
classifier: inserted / wedged / not inserted, in koop's geometry).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time

import numpy as np
from scipy import stats

from koopcli.metrics import t_interval
from koopcli.params import load_params
from koopcli.systems.mujoco import MujocoConfig, MujocoScene
from koopcli.systems.peg import Peg
from koopcli.systems.peg import task as peg_task

MJ_STEP = 0.0005
"""The shipped scene's timestep, s; the common output grid."""


def koop_to_mujoco(x: np.ndarray) -> np.ndarray:
    """koop's peg state (..., 6) ``[x, y, theta, xdot, ydot, thetadot]`` as the MuJoCo
    scene's state ``[qpos x, z, theta, qvel x, z, theta]`` (same origin, tilt mirrored)."""
    out = np.array(x, dtype=np.float64, copy=True)
    out[..., 2] *= -1.0
    out[..., 5] *= -1.0
    return out


def mujoco_to_koop(x: np.ndarray) -> np.ndarray:
    """The inverse of :func:`koop_to_mujoco` (the map is its own inverse)."""
    return koop_to_mujoco(x)


def wilson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of the proportion ``k / n``."""
    z = float(stats.norm.ppf(0.5 + confidence / 2.0))
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def classify(peg: Peg, x: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """koop's outcome (index into ``OUTCOMES``) and left-domain flag of drops (n, steps, 6)
    in koop's coordinates."""
    cfg = peg.config
    settle = peg.settle_samples(dt) or 0
    tilt = cfg.domain_tilt_max_deg
    win = peg_task.task_windows(peg.geometry, x, settle,
                                None if tilt is None else math.radians(tilt))
    out = peg_task.classify(peg.geometry, x, win["task_end"], settle, cfg.wedge_slide_max)
    return out.outcome, win["left_domain"]


def bottom_depth(peg: Peg, x: np.ndarray) -> np.ndarray:
    """Depth of the lower bottom corner below the top surface, m, states (..., 6)."""
    geo = peg.geometry
    return geo.chamfer_depth + peg_task.depth_below_c(geo, x)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-drops", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=0.2, help="s, each drop")
    ap.add_argument("--params", default="params.yaml")
    args = ap.parse_args()
    load = os.getloadavg()[0]

    peg = Peg(load_params(args.params).simulate["peg"])
    mj = MujocoScene(MujocoConfig(dt=MJ_STEP, duration=args.duration))
    n_steps = int(round(args.duration / MJ_STEP)) + 1
    t = MJ_STEP * np.arange(n_steps)
    x0 = peg.sample_initial_states(args.n_drops, np.random.default_rng(args.seed))

    tic = time.perf_counter()
    res_koop = peg.simulate(x0, t)
    t_koop = time.perf_counter() - tic
    tic = time.perf_counter()
    res_mj = mj.simulate(koop_to_mujoco(x0), t)
    t_mj = time.perf_counter() - tic
    x_koop, x_mj = res_koop.x, mujoco_to_koop(res_mj.x)
    # the mapping's check: before either simulator's first contact both are ballistic
    touched = np.maximum.accumulate((res_koop.per_sample["contact"] > 0)
                                    | res_mj.per_sample["contact"], axis=1)
    free = ~touched
    flight = np.abs(x_mj[..., :3] - x_koop[..., :3])[free]

    names = peg_task.OUTCOMES
    o_koop, left_koop = classify(peg, x_koop, MJ_STEP)
    o_mj, left_mj = classify(peg, x_mj, MJ_STEP)
    n = args.n_drops
    agree = int(np.sum(o_koop == o_mj))
    lo, hi = wilson(agree, n)

    import mujoco
    import numba

    print(f"## MuJoCo's peg against koop's peg: {n} drops of {args.duration} s, seed "
          f"{args.seed}\n")
    print(f"Machine: {platform.machine()}, {os.cpu_count()} cores, load average "
          f"{load:.2f} before the run; MuJoCo {mujoco.__version__}, numba "
          f"{numba.__version__} ({numba.get_num_threads()} threads). Wall: koop "
          f"{t_koop:.2f} s (any numba compilation included), MuJoCo {t_mj:.2f} s.\n")
    print(f"Free flight (the {int(free.sum())} samples before either simulator's first "
          f"contact): largest difference {flight[:, 0].max() * 1e3:.4f} mm in x, "
          f"{flight[:, 1].max() * 1e3:.4f} mm in y, {np.degrees(flight[:, 2].max()):.2e} "
          f"deg in theta (MuJoCo's semi-implicit Euler step against koop's integration).\n")
    print("| koop \\ MuJoCo | " + " | ".join(names) + " | total |")
    print("|---|" + "---|" * (len(names) + 1))
    for a, name in enumerate(names):
        row = [int(np.sum((o_koop == a) & (o_mj == b))) for b in range(len(names))]
        print(f"| {name} | " + " | ".join(map(str, row)) + f" | {sum(row)} |")
    cols = [int(np.sum(o_mj == b)) for b in range(len(names))]
    print("| total | " + " | ".join(map(str, cols)) + f" | {n} |\n")
    print(f"Agreement: {agree}/{n} = {agree / n:.2f} (Wilson 95%: {lo:.2f}-{hi:.2f}). "
          f"Drops that tilt past {peg.config.domain_tilt_max_deg} deg inside their task "
          f"window: koop {int(left_koop.sum())}, MuJoCo {int(left_mj.sum())}.\n")

    d = x_mj[:, -1, :3] - x_koop[:, -1, :3]
    scale = np.array([1e3, 1e3, 180.0 / math.pi])
    signed = t_interval(d * scale)
    absolute = t_interval(np.abs(d) * scale)
    depth_k = t_interval(bottom_depth(peg, x_koop[:, -1]) * 1e3)
    depth_m = t_interval(bottom_depth(peg, x_mj[:, -1]) * 1e3)
    print(f"Final pose at t = {t[-1]:.3f} s, MuJoCo minus koop (koop's frame), mean with "
          "95% t interval:\n")
    print("| | x (mm) | y (mm) | theta (deg) |")
    print("|---|---|---|---|")
    for label, iv in (("signed", signed), ("absolute", absolute)):
        cells = [f"{iv.mean[j]:+.3f} [{iv.low[j]:+.3f}, {iv.high[j]:+.3f}]" for j in range(3)]
        print(f"| {label} | " + " | ".join(cells) + " |")
    print(f"\nLower bottom corner below the top surface at the end (mm): koop "
          f"{depth_k.mean:.2f} [{depth_k.low:.2f}, {depth_k.high:.2f}], MuJoCo "
          f"{depth_m.mean:.2f} [{depth_m.low:.2f}, {depth_m.high:.2f}] (hole bottom: "
          f"{peg.geometry.hole_depth * 1e3:.0f}).")


if __name__ == "__main__":
    main()
