"""Scoring and plotting a VO run against ground truth (shared by `kartvo odometry`, `kartvo
compare` and the demo stage). Plots use matplotlib's Agg backend and atomic writes."""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vo.fileio import atomic_write_bytes
from vo.trajectory import Trajectory, associate


@dataclass(frozen=True)
class Score:
    ate_sim3: float
    ate_se3: float
    rpe_trans: float          # Sim(3)-aligned, per frame (m)
    rpe_rot_deg: float        # per frame (deg)
    n: int
    gt: Trajectory            # the ground truth and estimate poses that were paired
    est_aligned: Trajectory
    errors: np.ndarray        # per paired frame ATE (m), Sim(3)


def paired(gt: Trajectory, est: Trajectory) -> tuple[Trajectory, Trajectory]:
    """GT and estimate restricted to the frames both have (by timestamp, else by index)."""
    if len(gt) == len(est) and np.allclose(gt.timestamps, est.timestamps, atol=1e-6):
        return gt, est
    ia, ib = associate(gt, est, max_dt=0.02)
    if len(ia) < 3 and len(gt) >= len(est):
        n = len(est)
        return gt.subset(np.arange(n)), est
    return gt.subset(ia), est.subset(ib)


def score(gt: Trajectory, est: Trajectory) -> Score | None:
    """ATE (Sim(3) and SE(3) alignment) and RPE of ``est``; ``None`` if fewer than 3 pairs."""
    from vo.evaluate import ate, rpe

    g, e = paired(gt, est)
    if len(g) < 3:
        return None
    a = ate(g, e, "sim3")
    a3 = ate(g, e, "se3")
    aligned = a.aligned
    r = rpe(g, Trajectory(e.timestamps, aligned))
    return Score(a.rmse, a3.rmse, r.trans.rmse, r.rot_deg.rmse, len(g), g,
                 Trajectory(e.timestamps, aligned), a.errors)


def _top_axes(tr: Trajectory) -> tuple[int, int]:
    """The two world axes of a top view: those not along the first camera's down (y) axis
    (KITTI/TUM camera-frame worlds: x-z; the kart's ENU world: x-y)."""
    if len(tr) == 0:
        return 0, 1
    down = np.abs(tr.poses[0, :3, 1])
    a, b = sorted(int(i) for i in np.argsort(down)[:2])
    return a, b


def _save_fig(fig, path: Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def plot_trajectories(path: str | Path, gt: Trajectory | None,
                      estimates: dict[str, Trajectory], title: str = "") -> Path:
    """Top view of ground truth and estimates (already aligned to the ground truth)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    i, j = _top_axes(gt if gt is not None else next(iter(estimates.values())))
    fig, ax = plt.subplots(figsize=(7, 6))
    if gt is not None:
        ax.plot(gt.positions[:, i], gt.positions[:, j], "k-", lw=2.5, label="ground truth")
    for name, tr in estimates.items():
        ax.plot(tr.positions[:, i], tr.positions[:, j], lw=1.2, label=name)
    names = "xyz"
    ax.set_xlabel(f"{names[i]} (m)")
    ax.set_ylabel(f"{names[j]} (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    ax.set_title(title or "trajectories (top view)")
    return _save_fig(fig, Path(path))


def plot_errors(path: str | Path, timestamps: np.ndarray, errors: np.ndarray,
                title: str = "") -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3))
    ax.plot(np.asarray(timestamps) - timestamps[0], errors, "r-")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("position error (m)")
    ax.grid(True, alpha=0.3)
    ax.set_title(title or "per-frame error after Sim(3) alignment")
    return _save_fig(fig, Path(path))
