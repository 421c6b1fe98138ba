"""Small valid inputs (image folders, recordings, tubs, trajectories, labels) and bad variants of
them, written from code into a test's temp folder. Every builder takes the folder to write into.

Everything here is tiny (a handful of 96x64 images) so a case costs milliseconds: the commands
must reject bad input before any long work starts.
"""

from __future__ import annotations

import json
import struct
import zlib
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

W, H = 96, 64

Maker = Callable[[Path], None]
Content = bytes | str | Maker


def texture(seed: int = 0, w: int = W, h: int = H) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 255, (h // 8 + 1, w // 8 + 1, 3), dtype=np.uint8)
    return cv2.resize(img, (w, h), interpolation=cv2.INTER_NEAREST)


def png(seed: int = 0, w: int = W, h: int = H) -> bytes:
    return cv2.imencode(".png", texture(seed, w, h))[1].tobytes()


def jpg(seed: int = 0) -> bytes:
    return cv2.imencode(".jpg", texture(seed))[1].tobytes()


def png16() -> bytes:
    img = (texture(3)[:, :, 0].astype(np.uint16) * 257)
    return cv2.imencode(".png", img)[1].tobytes()


def png_huge_header(w: int = 200_000, h: int = 200_000) -> bytes:
    """A PNG whose header claims w x h pixels, followed by a few bytes of data."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 64))
            + chunk(b"IEND", b""))


# kinds of bad image file content: name -> (bytes, the problem the message should name)
BAD_IMAGES: dict[str, bytes] = {
    "zero-byte": b"",
    "truncated": png()[:120],
    "text-as-png": b"this is not an image\n",
    "tiny-3x2": png(0, 3, 2),
    "huge-header": png_huge_header(),
    "random-bytes": np.random.default_rng(5).integers(0, 255, 3000, dtype=np.uint8).tobytes(),
}


def intrinsics(w: int = W, h: int = H) -> str:
    return json.dumps({"fx": 80.0, "fy": 80.0, "cx": (w - 1) / 2, "cy": (h - 1) / 2,
                       "width": w, "height": h, "distortion": []})


def write(root: Path, rel: str, content: Content) -> None:
    p = root / rel
    p.parent.mkdir(parents=True, exist_ok=True)
    if callable(content):
        content(p)
    elif isinstance(content, bytes):
        p.write_bytes(content)
    else:
        p.write_text(content, encoding="utf-8")


def image_folder(n: int = 4, image: bytes | None = None, ext: str = ".png") -> dict[str, Content]:
    """imgs/000000.png ... (a plain folder of images, no calibration)."""
    return {f"imgs/{i:06d}{ext}": (png(i) if image is None else image) for i in range(n)}


def seq_folder(image: bytes | None = None, **extra: Content) -> dict[str, Content]:
    """seq/: the shared-data layout (images/ + intrinsics.json + times.txt + poses.txt)."""
    files: dict[str, Content] = {f"seq/images/{i:06d}.png": (png(i) if image is None else image)
                                 for i in range(4)}
    files["seq/intrinsics.json"] = intrinsics()
    files["seq/times.txt"] = "".join(f"{0.1 * i:.1f}\n" for i in range(4))
    files["seq/poses.txt"] = "".join(f"1 0 0 {0.1 * i:.1f} 0 1 0 0 0 0 1 0\n" for i in range(4))
    files.update({f"seq/{k}": v for k, v in extra.items()})
    return files


def recording(image: bytes | None = None, n: int = 4, **override: Content) -> dict[str, Content]:
    """rec/: a minimal kart recording (one centre camera, controls, ground truth)."""
    files: dict[str, Content] = {
        "rec/recording.json": json.dumps({"format": "kartvo-recording/1", "cameras": ["centre"],
                                          "fps": 10, "synthetic": False}),
        "rec/controls.csv": "index,timestamp,steer,throttle,brake\n" + "".join(
            f"{i},{0.1 * i:.1f},0.1,0.3,0\n" for i in range(n)),
        "rec/centre/intrinsics.json": intrinsics(),
        "rec/groundtruth/centre_tum.txt": "".join(
            f"{0.1 * i:.1f} {0.1 * i:.1f} 0 0 0 0 0 1\n" for i in range(n)),
    }
    for i in range(n):
        files[f"rec/centre/images/{i:06d}.png"] = png(i) if image is None else image
    for k, v in override.items():
        files[f"rec/{k}"] = v
    return files


def tub(image: bytes | None = None, catalog: str | None = None, manifest: str | None = None,
        n: int = 4) -> dict[str, Content]:
    """tub/: a minimal donkeycar tub v2."""
    man = "\n".join([json.dumps(["cam/image_array", "user/angle", "user/throttle", "user/mode"]),
                     json.dumps(["image_array", "float", "float", "str"]), "{}", "{}",
                     json.dumps({"paths": ["catalog_0.catalog"], "current_index": n,
                                 "max_len": 1000, "deleted_indexes": []})]) + "\n"
    cat = "".join(json.dumps({"_index": i, "_timestamp_ms": 1000 + 50 * i,
                              "cam/image_array": f"{i}_cam_image_array_.jpg",
                              "user/angle": -0.2, "user/throttle": 0.3,
                              "user/mode": "user"}) + "\n" for i in range(n))
    files: dict[str, Content] = {"tub/manifest.json": man if manifest is None else manifest,
                                 "tub/catalog_0.catalog": cat if catalog is None else catalog,
                                 "tub/catalog_0.catalog_manifest": "{}\n"}
    for i in range(n):
        files[f"tub/images/{i}_cam_image_array_.jpg"] = jpg(i) if image is None else image
    return files


def tum_text(n: int = 6, dt: float = 0.1) -> str:
    return "".join(f"{dt * i:.3f} {0.5 * i:.3f} 0 {0.1 * i:.3f} 0 0 0 1\n" for i in range(n))


def kitti_text(n: int = 6) -> str:
    return "".join(f"1 0 0 {0.5 * i:.3f} 0 1 0 0 0 0 1 {0.1 * i:.3f}\n" for i in range(n))


def labels(entries: list[dict] | None = None, fmt: str = "kartvo-lane-labels/1",
           negatives: list | None = None) -> str:
    if entries is None:
        entries = [{"file": f"imgs/{i:06d}.png", "width": W, "height": H,
                    "left": [10.0, 63.0, 40.0, 33.0], "right": [86.0, 63.0, 56.0, 33.0]}
                   for i in range(2)]
    d: dict = {"format": fmt, "images": entries}
    if negatives is not None:
        d["negatives"] = negatives
    return json.dumps(d)


def labelled_images(**kw) -> dict[str, Content]:
    """lab/labels.json + lab/imgs/ (two labelled images)."""
    files: dict[str, Content] = {f"lab/imgs/{i:06d}.png": png(i) for i in range(2)}
    files["lab/labels.json"] = labels(**kw)
    return files


def chessboard(board: tuple[int, int] = (9, 6), sq: int = 24, seed: int = 0) -> bytes:
    """A synthetic photo of a chessboard with ``board`` inner corners (slightly warped)."""
    cols, rows = board[0] + 1, board[1] + 1
    img = np.full(((rows + 2) * sq, (cols + 2) * sq), 255, np.uint8)
    for r in range(rows):
        for c in range(cols):
            if (r + c) % 2 == 0:
                img[(r + 1) * sq:(r + 2) * sq, (c + 1) * sq:(c + 2) * sq] = 0
    h, w = img.shape
    rng = np.random.default_rng(seed)
    src = np.float32([[0, 0], [w, 0], [w, h], [0, h]])
    dst = src + rng.uniform(-0.06, 0.06, (4, 2)).astype(np.float32) * np.float32([w, h])
    out = cv2.warpPerspective(img, cv2.getPerspectiveTransform(src, dst), (w, h),
                              borderValue=255)
    return cv2.imencode(".png", out)[1].tobytes()


KITTI_CALIB = "P0: 80 0 47.5 0 0 80 31.5 0 0 0 1 0\n"


def kitti_seq(image: bytes | None = None, **override: Content) -> dict[str, Content]:
    """kit/sequences/00/: the official KITTI odometry layout (image_0, calib.txt, times.txt,
    poses/00.txt)."""
    files: dict[str, Content] = {f"kit/sequences/00/image_0/{i:06d}.png":
                                 (png(i) if image is None else image) for i in range(4)}
    files["kit/sequences/00/calib.txt"] = KITTI_CALIB
    files["kit/sequences/00/times.txt"] = "".join(f"{0.1 * i:.1f}\n" for i in range(4))
    files["kit/poses/00.txt"] = kitti_text(4)
    files.update({f"kit/{k}": v for k, v in override.items()})
    return files


def tum_rgbd(image: bytes | None = None, **override: Content) -> dict[str, Content]:
    """fr1/: the official TUM RGB-D layout (rgb.txt, rgb/, groundtruth.txt, a calibration)."""
    files: dict[str, Content] = {f"fr1/rgb/{i}.png": (png(i) if image is None else image)
                                 for i in range(4)}
    files["fr1/rgb.txt"] = "# timestamp filename\n" + "".join(
        f"{0.1 * i:.3f} rgb/{i}.png\n" for i in range(4))
    files["fr1/groundtruth.txt"] = tum_text(8, 0.05)
    files["fr1/intrinsics.json"] = intrinsics()
    files.update({f"fr1/{k}": v for k, v in override.items()})
    return files


EUROC_SENSOR = ("sensor_type: camera\ncamera_model: pinhole\nintrinsics: [80, 80, 47.5, 31.5]\n"
                "distortion_model: radial-tangential\ndistortion_coefficients: [0, 0, 0, 0]\n"
                "resolution: [96, 64]\nT_BS:\n  cols: 4\n  rows: 4\n  data: [1, 0, 0, 0, 0, 1, 0,"
                " 0, 0, 0, 1, 0, 0, 0, 0, 1]\n")


def euroc(image: bytes | None = None, **override: Content) -> dict[str, Content]:
    """mh/mav0/cam0/: the EuRoC / ASL layout (data.csv, data/, sensor.yaml)."""
    ts = [1_000_000_000 + 50_000_000 * i for i in range(4)]
    files: dict[str, Content] = {f"mh/mav0/cam0/data/{t}.png": (png(i) if image is None
                                                                else image)
                                 for i, t in enumerate(ts)}
    files["mh/mav0/cam0/data.csv"] = "#timestamp [ns],filename\n" + "".join(
        f"{t},{t}.png\n" for t in ts)
    files["mh/mav0/cam0/sensor.yaml"] = EUROC_SENSOR
    files.update({f"mh/mav0/{k}": v for k, v in override.items()})
    return files
