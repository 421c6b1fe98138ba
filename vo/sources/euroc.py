"""EuRoC MAV / ASL folders.

```
MH_01_easy/                      (the folder given, or its mav0/, or mav0/cam0/)
  mav0/cam0/data.csv             "#timestamp [ns],filename"
  mav0/cam0/data/1403636579763555584.png ...
  mav0/cam0/sensor.yaml          intrinsics [fu, fv, cu, cv], resolution, radial-tangential
                                 distortion_coefficients, T_BS (camera in the body frame)
  mav0/state_groundtruth_estimate0/data.csv   optional GT of the body (IMU) frame:
                                 t[ns], p xyz, q wxyz, ...
```
Images are 752x480 grey, **distorted** (the camera carries the distortion). GT camera poses
are ``T_W_B(t) · T_B_C`` (T_B_C = cam0 ``T_BS``), interpolated at the image times.
"""

from __future__ import annotations

import csv
import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from vo.camera import PinholeCamera, parse_yaml
from vo.errors import VOError
from vo.fileio import read_error
from vo.sources.folder import GT_MAX_DT, GT_MAX_GAP
from vo.sources.imageio import ImageSequence, pick_camera, reject_unknown_options
from vo.trajectory import Trajectory, quat_to_rot

log = logging.getLogger("vo.sources.euroc")


def _cam_dir(path: Path, cam: int = 0) -> Path | None:
    for c in (path / "mav0" / f"cam{cam}", path / f"cam{cam}", path):
        if (c / "data.csv").is_file() and (c / "data").is_dir():
            return c
    return None


def detect(path: Path) -> bool:
    return path.is_dir() and _cam_dir(path) is not None


def _read_csv_rows(path: Path) -> list[list[str]]:
    try:
        with path.open(newline="", encoding="utf-8") as f:
            return [r for r in csv.reader(f) if r and not r[0].lstrip().startswith("#")]
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise VOError(f"cannot read: {read_error(e)}", path) from None


def _t_bs(sensor_yaml: Path) -> np.ndarray:
    try:
        d = parse_yaml(sensor_yaml.read_text(encoding="utf-8"), sensor_yaml)
    except (OSError, UnicodeDecodeError) as e:
        raise VOError(f"cannot read: {read_error(e)}", sensor_yaml) from None
    tbs = d.get("T_BS") if isinstance(d, dict) else None
    data = tbs.get("data") if isinstance(tbs, dict) else tbs
    if data is None:
        return np.eye(4)
    try:
        T = np.asarray(data, dtype=np.float64).reshape(4, 4)
    except (TypeError, ValueError):
        raise VOError("T_BS must be 16 numbers", sensor_yaml) from None
    return T


def read_groundtruth(path: Path) -> Trajectory:
    """EuRoC ``state_groundtruth_estimate0/data.csv`` (body poses, quaternion w first)."""
    rows = _read_csv_rows(path)
    if not rows:
        raise VOError("no ground-truth rows", path)
    try:
        a = np.array([[float(v) for v in r[:8]] for r in rows])
    except ValueError:
        raise VOError("not numeric: expected t[ns], px, py, pz, qw, qx, qy, qz, ...", path) \
            from None
    if a.ndim != 2 or a.shape[1] != 8 or not np.all(np.isfinite(a)):
        raise VOError("expected at least 8 finite numbers per row", path)
    poses = np.tile(np.eye(4), (len(a), 1, 1))
    try:
        poses[:, :3, :3] = quat_to_rot(a[:, [5, 6, 7, 4]])
    except VOError as e:
        raise VOError(e.message, path) from None
    poses[:, :3, 3] = a[:, 1:4]
    return Trajectory(a[:, 0] * 1e-9, poses)


def open(path: Path, camera: PinholeCamera | str | Path | None = None, *, cam: int = 0,
         max_frames: int | None = None, stride: int = 1, indices: Sequence[int] | None = None,
         grey: bool | None = None,
         **kw) -> ImageSequence:
    """Open a EuRoC/ASL sequence (see the module doc)."""
    reject_unknown_options(kw, "euroc")
    path = Path(path)
    cdir = _cam_dir(path, cam)
    if cdir is None:
        raise VOError(f"not a EuRoC folder (no mav0/cam{cam}/data.csv with data/)", path)
    rows = _read_csv_rows(cdir / "data.csv")
    if not rows:
        raise VOError("no images listed", cdir / "data.csv")
    try:
        t_ns = np.array([int(r[0]) for r in rows], dtype=np.int64)
        names = [r[1].strip() for r in rows]
    except (ValueError, IndexError):
        raise VOError("expected 'timestamp_ns,filename' rows", cdir / "data.csv") from None
    files = [cdir / "data" / n for n in names]
    times = t_ns.astype(np.float64) * 1e-9
    sensor = cdir / "sensor.yaml"
    cam_model = pick_camera(camera if camera is not None else
                            (sensor if sensor.is_file() else None), files, cdir)
    gt_poses = gt_mask = None
    mav0 = cdir.parent
    gt_file = mav0 / "state_groundtruth_estimate0" / "data.csv"
    if gt_file.is_file():
        body = read_groundtruth(gt_file)
        T_bc = _t_bs(sensor) if sensor.is_file() else np.eye(4)
        found, gt_mask = body.interpolate(times, max_gap=GT_MAX_GAP, max_dt=GT_MAX_DT)
        gt_poses = np.tile(np.eye(4), (len(times), 1, 1))
        gt_poses[gt_mask] = found.poses @ T_bc
        if not gt_mask.all():
            log.warning("%s: %d of %d frames have no ground truth near their time", gt_file,
                        int((~gt_mask).sum()), len(times))
    return ImageSequence(cdir, cam_model, files, times, None, gt_poses, gt_mask, kind="euroc",
                         max_frames=max_frames, stride=stride, indices=indices, grey=grey)
