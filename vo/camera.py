"""Pinhole camera model with OpenCV distortion, and its calibration-file loaders.

Loaders (see :func:`load_camera`): ``intrinsics.json`` (fx, fy, cx, cy, width, height,
distortion in OpenCV order k1, k2, p1, p2[, k3...]), KITTI ``calib.txt`` (the P0 line, with or
without its ``P0:`` label), OpenCV YAML (``cv2.FileStorage``: camera_matrix +
distortion_coefficients) and ROS ``camera_info`` YAML.
"""

from __future__ import annotations

import functools
import json
import re
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from vo.errors import VOError


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics of one camera. ``dist`` holds OpenCV distortion coefficients (may be empty)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    dist: tuple[float, ...] = field(default=())

    def __post_init__(self) -> None:
        if not (np.isfinite(self.fx) and np.isfinite(self.fy) and self.fx > 0 and self.fy > 0):
            raise VOError(
                f"focal length must be positive and finite, got fx={self.fx}, fy={self.fy}")
        if not (np.isfinite(self.cx) and np.isfinite(self.cy)):
            raise VOError(f"principal point must be finite, got cx={self.cx}, cy={self.cy}")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise VOError(f"image size must be positive, got {self.width}x{self.height}")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        object.__setattr__(self, "dist", tuple(float(d) for d in self.dist))

    @property
    def K(self) -> np.ndarray:  # noqa: N802 - the usual name
        """3×3 intrinsic matrix."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )

    @property
    def dist_array(self) -> np.ndarray:
        return np.asarray(self.dist, dtype=np.float64)

    @property
    def is_distorted(self) -> bool:
        return any(abs(d) > 0.0 for d in self.dist)

    @property
    def size(self) -> tuple[int, int]:
        """(width, height), the order OpenCV expects."""
        return (self.width, self.height)

    def undistorted(self) -> PinholeCamera:
        """The same intrinsics without distortion (for undistorted images or points)."""
        return replace(self, dist=())

    def scaled(self, factor: float) -> PinholeCamera:
        """Intrinsics for the image resized by ``factor`` (pixel centres kept consistent)."""
        return PinholeCamera(
            fx=self.fx * factor,
            fy=self.fy * factor,
            cx=(self.cx + 0.5) * factor - 0.5,
            cy=(self.cy + 0.5) * factor - 0.5,
            width=round(self.width * factor),
            height=round(self.height * factor),
            dist=self.dist,
        )

    def undistort_points(self, pts: np.ndarray) -> np.ndarray:
        """Pixel points (N×2) with distortion removed, still in pixels of :meth:`undistorted`."""
        pts = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        if not self.is_distorted or len(pts) == 0:
            return pts.copy()
        import cv2

        out = cv2.undistortPoints(pts.reshape(-1, 1, 2), self.K, self.dist_array, P=self.K)
        return out.reshape(-1, 2)

    def project(self, pts_cam: np.ndarray) -> np.ndarray:
        """Project N×3 camera-frame points (z forward) to N×2 pixels, ignoring distortion."""
        p = np.asarray(pts_cam, dtype=np.float64).reshape(-1, 3)
        z = p[:, 2]
        return np.column_stack((self.fx * p[:, 0] / z + self.cx, self.fy * p[:, 1] / z + self.cy))


# ---- calibration files -----------------------------------------------------------------------

_DIST_LENGTHS = (0, 4, 5, 8, 12, 14)  # lengths OpenCV accepts for distortion vectors


def load_camera(path: str | Path, size: tuple[int, int] | None = None) -> PinholeCamera:
    """Read a calibration file, deciding the format by extension and content.

    Formats: ``intrinsics.json``; KITTI ``calib.txt`` (``P0`` line, labelled or not); OpenCV
    YAML/XML as ``cv2.FileStorage`` writes them (``camera_matrix``,
    ``distortion_coefficients``, ``image_width``/``image_height``); ROS ``camera_info`` YAML;
    EuRoC ``sensor.yaml``.
    ``size`` = (width, height) is used when the file does not give the image size (KITTI).
    Anything malformed raises :class:`VOError` naming the file and the problem.
    """
    p = Path(path)
    text = _read_text(p)
    if not text.strip():
        raise VOError("calibration file is empty", p)
    ext = p.suffix.lower()
    head = text.lstrip()[:1]
    if ext == ".json" or head in ("{", "["):
        return camera_from_json_text(text, p, size)
    if ext == ".xml" or head == "<":
        return camera_from_opencv_xml(text, p, size)
    if ext in (".yaml", ".yml") or "!!opencv-matrix" in text or _looks_like_yaml(text):
        return camera_from_yaml_text(text, p, size)
    return camera_from_kitti_text(text, p, size)


def _read_text(p: Path) -> str:
    from vo.fileio import read_user_text

    return read_user_text(p, "calibration file")


def _looks_like_yaml(text: str) -> bool:
    for line in text.splitlines():
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        if s.startswith("%YAML") or s == "---":
            return True
        key = s.split(":", 1)[0]
        return ":" in s and key.strip() not in ("P0", "P1", "P2", "P3") and not _is_number(key)
    return False


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def _finite_float(v: object, what: str, path: Path | None) -> float:
    if isinstance(v, bool):
        raise VOError(f"{what} must be a number, got {v!r}", path)
    try:
        f = float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise VOError(f"{what} must be a number, got {str(v)[:40]!r}", path) from None
    if not np.isfinite(f):
        raise VOError(f"{what} is not finite ({f})", path)
    return f


def _size_int(v: object, what: str, path: Path | None) -> int:
    f = _finite_float(v, what, path)
    if f != int(f) or f <= 0 or f > 1e6:
        raise VOError(f"{what} must be a positive whole number, got {v!r}", path)
    return int(f)


def _dist_tuple(v: object, path: Path | None) -> tuple[float, ...]:
    if v is None:
        return ()
    if isinstance(v, np.ndarray):
        v = v.ravel().tolist()
    if not isinstance(v, list | tuple):
        raise VOError("distortion must be a list of numbers", path)
    if len(v) == 1 and isinstance(v[0], list | tuple):  # a 1xN matrix written as [[...]]
        v = v[0]
    d = tuple(_finite_float(x, "distortion coefficient", path) for x in v)
    if len(d) not in _DIST_LENGTHS:
        raise VOError(f"distortion has {len(d)} coefficients; OpenCV takes 4, 5, 8, 12 or 14",
                      path)
    return d if any(d) else ()  # all zeros = no distortion (so files round-trip exactly)


def _make(fx: float, fy: float, cx: float, cy: float, width: int | None, height: int | None,
          dist: tuple[float, ...], path: Path | None) -> PinholeCamera:
    if width is None or height is None:
        raise VOError("image size unknown: the file does not give width/height; pass size= "
                      "(or --calib / camera= with a file that has it)", path)
    try:
        return PinholeCamera(float(fx), float(fy), float(cx), float(cy), int(width), int(height),
                             dist)
    except VOError as e:
        raise VOError(e.message, path) from None


def camera_from_json_text(text: str, path: Path | None = None,
                          size: tuple[int, int] | None = None) -> PinholeCamera:
    """An ``intrinsics.json`` document (fx, fy, cx, cy, width, height, distortion)."""
    try:
        d = json.loads(text)
    except (json.JSONDecodeError, RecursionError) as e:
        raise VOError(f"not valid JSON ({getattr(e, 'msg', 'too deeply nested')})", path) from None
    if not isinstance(d, dict):
        raise VOError("expected a JSON object with fx, fy, cx, cy, width, height", path)
    if "K" in d and not all(k in d for k in ("fx", "fy", "cx", "cy")):
        K = _matrix(d["K"], 3, 3, "K", path)
        d = {**d, "fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}
    missing = [k for k in ("fx", "fy", "cx", "cy") if k not in d]
    if missing:
        raise VOError(f"missing key(s) {', '.join(missing)}", path)
    w, h = d.get("width", size[0] if size else None), d.get("height", size[1] if size else None)
    return _make(
        _finite_float(d["fx"], "fx", path), _finite_float(d["fy"], "fy", path),
        _finite_float(d["cx"], "cx", path), _finite_float(d["cy"], "cy", path),
        None if w is None else _size_int(w, "width", path),
        None if h is None else _size_int(h, "height", path),
        _dist_tuple(d.get("distortion", d.get("dist")), path), path)


def _matrix(v: object, rows: int, cols: int, what: str, path: Path | None) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise VOError(f"{what} must be a {rows}x{cols} matrix of numbers", path) from None
    if a.size != rows * cols:
        raise VOError(f"{what} must have {rows * cols} numbers, got {a.size}", path)
    if not np.all(np.isfinite(a)):
        raise VOError(f"{what} has non-finite values", path)
    return a.reshape(rows, cols)


def camera_from_kitti_text(text: str, path: Path | None = None,
                           size: tuple[int, int] | None = None, label: str = "P0",
                           ) -> PinholeCamera:
    """KITTI ``calib.txt``: the ``P0`` projection matrix (the first line when unlabelled).

    ``label`` picks another camera of the official file (``P2`` = left colour camera); an
    unlabelled file gives its lines in P0, P1, P2, P3 order.
    """
    want = int(label[1:]) if label[:1] == "P" and label[1:].isdigit() else 0
    unlabelled: list[list[str]] = []
    p0: list[str] | None = None
    first: list[str] | None = None
    for lineno, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        tag, rest = (s.split(":", 1) if ":" in s else (None, s))
        vals = rest.split()
        if tag is not None and tag.strip() == f"P{want}":
            p0 = vals
            break
        if tag is None:
            if len(vals) != 12:
                raise VOError(f"line {lineno}: expected 12 numbers of a 3x4 projection matrix, "
                              f"got {len(vals)}", path)
            unlabelled.append(vals)
    if p0 is None and len(unlabelled) > want:
        first = unlabelled[want]
    vals = p0 if p0 is not None else first
    if vals is None:
        raise VOError(f"no P{want} line found (KITTI calib.txt needs 'P{want}: <12 numbers>' or "
                      "unlabelled lines of 12 numbers)", path)
    if len(vals) != 12:
        raise VOError(f"P{want} must have 12 numbers, got {len(vals)}", path)
    P = _matrix([_finite_float(v, f"P{want} entry", path) for v in vals], 3, 4, f"P{want}", path)
    if abs(P[2, 2]) < 1e-12:
        raise VOError(f"P{want}[2,2] is zero: not a projection matrix", path)
    P = P / P[2, 2]
    w, h = (size if size else (None, None))
    return _make(P[0, 0], P[1, 1], P[0, 2], P[1, 2], w, h, (), path)


def camera_from_opencv_xml(text: str, path: Path | None = None,
                           size: tuple[int, int] | None = None) -> PinholeCamera:
    """OpenCV ``FileStorage`` XML (``<opencv_storage>`` with ``camera_matrix`` ...).

    Read with the standard XML parser rather than ``cv2.FileStorage``, which can hang on
    malformed input (found by fuzzing: OpenCV 5.1's YAML reader loops forever on some texts).
    """
    import xml.etree.ElementTree as ET

    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        raise VOError(f"not valid XML ({e})", path) from None

    def node(*names: str) -> ET.Element | None:
        for n in names:
            el = root.find(n)
            if el is not None:
                return el
        return None

    def numbers(el: ET.Element) -> list[str]:
        data = el.find("data")
        return ((data.text if data is not None else el.text) or "").split()

    km = node("camera_matrix", "K", "Camera_Matrix")
    if km is None:
        raise VOError("no camera_matrix in OpenCV XML file", path)
    K = _matrix([_finite_float(v, "camera_matrix entry", path) for v in
                 numbers(km)], 3, 3, "camera_matrix", path)
    dm = node("distortion_coefficients", "dist_coeffs", "Distortion_Coefficients")
    dist = _dist_tuple(numbers(dm), path) if dm is not None else ()
    wn, hn = node("image_width"), node("image_height")
    w = _size_int((wn.text or "").strip(), "image_width", path) if wn is not None else None
    h = _size_int((hn.text or "").strip(), "image_height", path) if hn is not None else None
    if (w is None or h is None) and size:
        w, h = size
    return _make(K[0, 0], K[1, 1], K[0, 2], K[1, 2], w, h, dist, path)


MAX_YAML_BYTES = 1_000_000  # calibration files are a few kB; anything larger is not one
_OPENCV_HEADER = re.compile(r"\A\ufeff?%YAML:\d+\.\d+[ \t]*(?=\r?\n|\Z)")


@functools.cache
def _yaml_loader() -> type:
    """A ``yaml.SafeLoader`` for calibration files: ``!!opencv-matrix`` nodes as mappings
    (``rows``, ``cols``, ``dt``, ``data``) and no aliases (``*a``: a few of them nest into an
    exponentially large document)."""
    import yaml

    class CalibrationLoader(yaml.SafeLoader):
        def compose_node(self, parent, index):  # noqa: ANN001 - PyYAML's signature
            if self.check_event(yaml.AliasEvent):
                ev = self.peek_event()
                raise yaml.composer.ComposerError(
                    None, None, "aliases (*name) are not allowed in calibration files",
                    ev.start_mark)
            return super().compose_node(parent, index)

    def opencv_matrix(loader: yaml.SafeLoader, node: yaml.Node) -> dict:
        if not isinstance(node, yaml.MappingNode):
            raise yaml.constructor.ConstructorError(
                None, None, "!!opencv-matrix must be a mapping of rows, cols, dt and data",
                node.start_mark)
        return loader.construct_mapping(node, deep=True)

    CalibrationLoader.add_constructor("tag:yaml.org,2002:opencv-matrix", opencv_matrix)
    return CalibrationLoader


def parse_yaml(text: str, path: Path | None = None) -> object:
    """A calibration YAML text (OpenCV ``FileStorage``, ROS ``camera_info``, EuRoC/Kalibr
    ``sensor.yaml``) parsed by PyYAML's safe loader; OpenCV's ``%YAML:1.0`` header line (not
    valid YAML) is dropped and ``!!opencv-matrix`` nodes become mappings. Any malformed text is
    a :class:`VOError` naming ``path`` and the line.

    ``cv2.FileStorage`` is never used on these files: OpenCV 5.1's YAML reader loops forever on
    some malformed texts (found by fuzzing, tests/vo/test_camera.py)."""
    import yaml

    if len(text) > MAX_YAML_BYTES:
        raise VOError(f"too large for a calibration file ({len(text)} characters)", path)
    text = _OPENCV_HEADER.sub("", text, count=1)       # keeps the line numbers
    try:
        return yaml.load(text, Loader=_yaml_loader())  # noqa: S506 - a SafeLoader subclass
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        where = f"line {mark.line + 1}: " if mark is not None else ""
        problem = (e.problem or e.context or "malformed").strip()
        if "<stream end>" in problem and (e.context or "").startswith("while parsing a flow"):
            m = e.context_mark
            where = f"line {m.line + 1}: " if m is not None else where
            problem = "unclosed [ or { (the file ends inside it)"
        elif "could not determine a constructor for the tag" in problem:
            problem = f"unsupported YAML tag {problem.rsplit(' ', 1)[-1]}"
        raise VOError(f"not valid YAML: {where}{problem}", path) from None
    except yaml.YAMLError as e:
        raise VOError(f"not valid YAML: {str(e).splitlines()[0] if str(e) else 'malformed'}",
                      path) from None
    except RecursionError:
        raise VOError("not valid YAML: nested too deeply", path) from None
    except (ValueError, TypeError, OverflowError) as e:
        # a scalar that matches a YAML type but is out of its range (2001-13-45, 10**5000)
        raise VOError(f"not valid YAML: bad value ({str(e).splitlines()[0][:80]})",
                      path) from None


def camera_from_yaml_text(text: str, path: Path | None = None,
                          size: tuple[int, int] | None = None) -> PinholeCamera:
    """OpenCV ``FileStorage`` YAML, ROS ``camera_info`` YAML or EuRoC ``sensor.yaml``.

    Parsed by :func:`parse_yaml` (PyYAML's safe loader), not by ``cv2.FileStorage``, which
    can hang on malformed text.
    """
    d = parse_yaml(text, path)
    if not isinstance(d, dict):
        raise VOError("expected a YAML mapping of calibration keys", path)
    dist_v: object = None
    if "camera_matrix" in d:  # ROS camera_info, or OpenCV FileStorage YAML
        cm = d["camera_matrix"]
        data = cm.get("data") if isinstance(cm, dict) else cm
        K = _matrix(data, 3, 3, "camera_matrix.data", path)
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        dmodel = str(d.get("distortion_model", "plumb_bob"))
        if dmodel not in ("plumb_bob", "rational_polynomial", "radtan", "radial-tangential",
                          "None", "none"):
            raise VOError(f"distortion_model {dmodel!r} is not supported (plumb_bob / "
                          "rational_polynomial only; fisheye needs another camera model)", path)
        dc = d.get("distortion_coefficients")
        dist_v = dc.get("data") if isinstance(dc, dict) else dc
        w, h = d.get("image_width"), d.get("image_height")
    elif "intrinsics" in d:  # EuRoC / Kalibr sensor.yaml
        model = str(d.get("camera_model", "pinhole"))
        if model != "pinhole":
            raise VOError(f"camera_model {model!r} is not supported (pinhole only)", path)
        intr = d["intrinsics"]
        if not isinstance(intr, list) or len(intr) != 4:
            raise VOError("intrinsics must be [fu, fv, cu, cv]", path)
        fx, fy, cx, cy = (_finite_float(v, "intrinsics entry", path) for v in intr)
        dmodel = str(d.get("distortion_model", "radial-tangential"))
        if dmodel not in ("radial-tangential", "radtan", "plumb_bob", "none"):
            raise VOError(f"distortion_model {dmodel!r} is not supported (radial-tangential "
                          "only)", path)
        dist_v = d.get("distortion_coefficients")
        res = d.get("resolution")
        if res is not None and (not isinstance(res, list) or len(res) != 2):
            raise VOError("resolution must be [width, height]", path)
        w, h = (res if res is not None else (None, None))
    elif all(k in d for k in ("fx", "fy", "cx", "cy")):
        return camera_from_json_text(json.dumps(d, default=str), path, size)
    else:
        raise VOError("no camera_matrix (ROS camera_info) or intrinsics (EuRoC sensor.yaml) "
                      "key found", path)
    if (w is None or h is None) and size:
        w, h = size
    return _make(_finite_float(fx, "fx", path), _finite_float(fy, "fy", path),
                 _finite_float(cx, "cx", path), _finite_float(cy, "cy", path),
                 None if w is None else _size_int(w, "image_width", path),
                 None if h is None else _size_int(h, "image_height", path),
                 _dist_tuple(dist_v, path), path)


def opencv_yaml_text(camera: PinholeCamera, extra: dict[str, float | str] | None = None) -> str:
    """The camera as OpenCV ``FileStorage`` YAML text (what :func:`save_opencv_yaml` writes)."""
    import cv2

    fs = cv2.FileStorage(".yaml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
    fs.write("image_width", camera.width)
    fs.write("image_height", camera.height)
    fs.write("camera_matrix", camera.K)
    fs.write("distortion_coefficients",
             camera.dist_array.reshape(1, -1) if camera.dist else np.zeros((1, 5)))
    for k, v in (extra or {}).items():
        fs.write(k, v)
    return fs.releaseAndGetString()


def save_opencv_yaml(camera: PinholeCamera, path: str | Path,
                     extra: dict[str, float | str] | None = None) -> Path:
    """Write OpenCV YAML (readable by ``cv2.FileStorage`` and :func:`load_camera`) atomically."""
    from vo.fileio import atomic_write_text

    return atomic_write_text(path, opencv_yaml_text(camera, extra))


def camera_to_dict(camera: PinholeCamera) -> dict:
    return {"fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy,
            "width": camera.width, "height": camera.height, "distortion": list(camera.dist)}


def save_json(camera: PinholeCamera, path: str | Path, extra: dict | None = None) -> Path:
    """Write ``intrinsics.json`` (the shared-data layout) atomically."""
    from vo.fileio import atomic_write_json

    return atomic_write_json(path, {**camera_to_dict(camera), **(extra or {})})


def resolve_camera(camera: PinholeCamera | str | Path | None,
                   size: tuple[int, int] | None = None) -> PinholeCamera | None:
    """A ``camera=`` / ``--calib`` override: a camera, a calibration file, or ``None``."""
    if camera is None or isinstance(camera, PinholeCamera):
        return camera
    return load_camera(camera, size)


def nominal_camera(width: int, height: int, hfov_deg: float = 60.0) -> PinholeCamera:
    """A distortion-free camera with horizontal field of view ``hfov_deg``, centred."""
    if not (0.0 < hfov_deg < 179.0):
        raise VOError(f"horizontal field of view must be in (0, 179) degrees, got {hfov_deg}")
    f = (width / 2.0) / np.tan(np.radians(hfov_deg) / 2.0)
    return PinholeCamera(float(f), float(f), (width - 1) / 2.0, (height - 1) / 2.0, width, height)
