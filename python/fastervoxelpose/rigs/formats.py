"""Reading and writing camera rigs in the formats people have.

Every reader returns a :class:`CameraRig` in the project's convention (``x_cam = R (X - centre)``,
world mm, z up, OpenCV distortion ``k1 k2 p1 p2 k3``); every writer takes one. Formats:

=====================  ==========================================  ===============================
format                 reader / writer                              native convention
=====================  ==========================================  ===============================
canonical JSON         :func:`load_canonical` / :func:`save_canonical`  ours, exactly
CMU Panoptic JSON      :func:`load_panoptic` / :func:`save_panoptic`    ``R X + t``, cm, y down
VoxelPose JSON         :func:`load_voxelpose_json` / :func:`save_voxelpose_json`
                                                                    ``R (X - T)``, mm, z up
OpenCV YAML (EasyMocap) :func:`load_opencv_yaml` / :func:`save_opencv_yaml`  ``R X + T``, metres
Pose2Sim TOML          :func:`load_pose2sim_toml` / :func:`save_pose2sim_toml`  Rodrigues, metres
=====================  ==========================================  ===============================

See ``docs/cameras.md`` for each convention and how to convert from an OpenCV ``R|t``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Sequence

import cv2
import numpy as np
import yaml  # type: ignore[import-untyped]

from ..core.cameras import Camera, CameraRig
from ..core.validation import names_the_file

#: Panoptic (y-down, cm) -> ours (z-up, mm): X_ours = 10 * PANOPTIC_TO_Z_UP.T @ X_panoptic,
#: i.e. (x, y, z) -> 10 (x, z, -y); rotations become R_panoptic @ PANOPTIC_TO_Z_UP.
PANOPTIC_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def _field(doc: dict, key: str, path: str | Path, where: str) -> Any:
    if not isinstance(doc, dict) or key not in doc:
        raise ValueError(f"{path}: {where} lacks field {key!r}")
    return doc[key]


def _array(value: Any, shape: tuple[int, ...], path: str | Path, where: str) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{path}: {where}: expected numbers, got {value!r}") from exc
    if array.size != int(np.prod(shape)) or not np.all(np.isfinite(array)):
        raise ValueError(f"{path}: {where}: expected {int(np.prod(shape))} finite numbers {shape}, "
                         f"got shape {array.shape}")
    return array.reshape(shape)


def _camera(path: str | Path, where: str, build: Any) -> Camera:
    """Runs a Camera constructor and names the file and camera when it rejects the values."""
    try:
        return build()
    except ValueError as exc:
        raise ValueError(f"{path}: {where}: {exc}") from exc


# --- canonical JSON -------------------------------------------------------------------------------
@names_the_file()
def load_canonical(path: str | Path) -> CameraRig:
    """Our canonical rig JSON (``"format": "fastervoxelpose.rig/1"``, see :meth:`CameraRig.to_json`)."""
    try:
        doc = json.loads(Path(path).read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from exc
    if not isinstance(doc, dict) or doc.get("format") != "fastervoxelpose.rig/1":
        got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise ValueError(f"{path}: field 'format': expected 'fastervoxelpose.rig/1', got {got!r}")
    cameras = []
    for i, d in enumerate(_field(doc, "cameras", path, "the document")):
        where = f"cameras[{i}]"
        for key in ("R", "centre_mm", "fx", "fy", "cx", "cy", "dist_k1_k2_p1_p2_k3"):
            _field(d, key, path, where)
        cameras.append(_camera(path, where, lambda d=d: Camera.from_dict(d)))
    return CameraRig(tuple(cameras))


def save_canonical(rig: CameraRig, path: str | Path) -> None:
    """Writes our canonical rig JSON (lossless: floats are written with full precision)."""
    rig.to_json(path)


# --- CMU Panoptic -------------------------------------------------------------------------------
@names_the_file()
def load_panoptic(path: str | Path, names: Sequence[str]) -> CameraRig:
    """CMU Panoptic calibration JSON (``{"cameras": [{"name", "K", "distCoef", "R", "t", ...}]}``,
    y-down, cm), cameras selected and ordered by ``names`` (e.g. ``["00_03", "00_06"]``).

    The result is z-up and in mm: ``R = R_pan @ M``, ``centre = 10 M^T (-R_pan^T t_pan)`` with
    ``M = PANOPTIC_TO_Z_UP``; ``distCoef`` is already OpenCV ``k1 k2 p1 p2 k3``; the skew ``K[0,1]``
    is dropped (it is 0 for the HD cameras)."""
    try:
        doc = json.loads(Path(path).read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from exc
    by_name = {c.get("name"): c for c in _field(doc, "cameras", path, "the document")}
    cameras = []
    for name in names:
        if name not in by_name:
            raise ValueError(f"{path}: no camera named {name!r}; HD cameras are "
                             f"{sorted(n for n in by_name if str(n).startswith('00_'))}")
        c = by_name[name]
        where = f"camera {name!r}"
        R_pan = _array(_field(c, "R", path, where), (3, 3), path, f"{where} field 'R'")
        t_pan = _array(_field(c, "t", path, where), (3,), path, f"{where} field 't'")
        K = _array(_field(c, "K", path, where), (3, 3), path, f"{where} field 'K'")
        dist = np.asarray(_field(c, "distCoef", path, where), dtype=np.float64).ravel()
        centre = 10.0 * PANOPTIC_TO_Z_UP.T @ (-R_pan.T @ t_pan)
        size = (int(c["resolution"][0]), int(c["resolution"][1])) if "resolution" in c else None
        cameras.append(_camera(path, where, lambda: Camera.from_rotation_centre(
            R_pan @ PANOPTIC_TO_Z_UP, centre, K, dist.tolist(), image_size=size, name=name)))
    return CameraRig(tuple(cameras))


def save_panoptic(rig: CameraRig, path: str | Path) -> None:
    """Writes a Panoptic-style calibration JSON (y-down, cm, ``R X + t``) that :func:`load_panoptic`
    reads back to the same rig (up to float rounding). Camera names are kept; ``type`` is "hd"."""
    cams = []
    for cam in rig:
        R_pan = cam.R @ PANOPTIC_TO_Z_UP.T
        centre_pan = PANOPTIC_TO_Z_UP @ cam.centre / 10.0
        entry: dict[str, Any] = {"name": cam.name, "type": "hd", "K": cam.K.tolist(),
                                 "distCoef": cam.dist.tolist(), "R": R_pan.tolist(),
                                 "t": (-R_pan @ centre_pan).reshape(3, 1).tolist()}
        if cam.image_size is not None:
            entry["resolution"] = list(cam.image_size)
        cams.append(entry)
    Path(path).write_text(json.dumps({"calibDataSource": "fastervoxelpose", "cameras": cams}, indent=1))


# --- VoxelPose / Faster VoxelPose ---------------------------------------------------------------
@names_the_file()
def load_voxelpose_json(path: str | Path, image_size: tuple[int, int] | None = None,
                        sequence: str | None = None) -> CameraRig:
    """The VoxelPose / Faster VoxelPose camera JSON: Shelf/Campus style ``{"0": cam, "1": cam}`` or
    the demo style ``{sequence: [cam, ...]}``; each camera has ``R`` (world->camera), ``T`` (the
    camera centre in world mm), ``fx fy cx cy``, ``k`` (k1 k2 k3) and ``p`` (p1 p2). The format
    carries no image size: pass ``image_size`` (W, H) to attach one to every camera."""
    try:
        doc = json.loads(Path(path).read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from exc
    if not isinstance(doc, dict) or not doc:
        raise ValueError(f"{path}: expected a dict of cameras or of sequences, got {type(doc).__name__}")
    if all(isinstance(v, list) for v in doc.values()):
        if sequence is None:
            if len(doc) != 1:
                raise ValueError(f"{path}: holds sequences {list(doc)}; pass sequence=")
            sequence = next(iter(doc))
        if sequence not in doc:
            raise ValueError(f"{path}: no sequence {sequence!r}; sequences are {list(doc)}")
        entries = [(str(i), c) for i, c in enumerate(doc[sequence])]
    else:
        try:
            entries = [(str(k), v) for k, v in sorted(doc.items(), key=lambda kv: int(kv[0]))]
        except ValueError as exc:
            raise ValueError(f"{path}: expected camera keys '0', '1', ..., got {list(doc)}") from exc
    cameras = []
    for key, c in entries:
        where = f"camera {key}"
        if not isinstance(c, dict):
            raise ValueError(f"{path}: {where}: expected a dict, got {type(c).__name__}")
        missing = {"R", "T", "fx", "fy", "cx", "cy"} - set(c)
        if missing:
            raise ValueError(f"{path}: {where} lacks fields {sorted(missing)}")
        R = _array(c["R"], (3, 3), path, f"{where} field 'R'")
        T = _array(c["T"], (3,), path, f"{where} field 'T'")
        k = _array(c.get("k", [0, 0, 0]), (3,), path, f"{where} field 'k'")
        p = _array(c.get("p", [0, 0]), (2,), path, f"{where} field 'p'")
        K = np.array([[c["fx"], 0.0, c["cx"]], [0.0, c["fy"], c["cy"]], [0.0, 0.0, 1.0]], dtype=np.float64)
        cameras.append(_camera(path, where, lambda: Camera.from_rotation_centre(
            R, T, K, [k[0], k[1], p[0], p[1], k[2]], image_size=image_size, name=c.get("name", key))))
    return CameraRig(tuple(cameras))


def voxelpose_camera_dict(cam: Camera) -> dict[str, Any]:
    """One camera in the VoxelPose internal format (nested lists, as the demo file writes them)."""
    return {"R": cam.R.tolist(), "T": cam.centre.reshape(3, 1).tolist(), "fx": cam.fx, "fy": cam.fy,
            "cx": cam.cx, "cy": cam.cy, "k": cam.dist[[0, 1, 4]].reshape(3, 1).tolist(),
            "p": cam.dist[[2, 3]].reshape(2, 1).tolist()}


def save_voxelpose_json(rig: CameraRig, path: str | Path, sequence: str | None = None) -> None:
    """Writes the VoxelPose JSON: demo style ``{sequence: [cam, ...]}`` when ``sequence`` is given,
    else Shelf/Campus style ``{"0": cam, ...}``. Names and image sizes are not part of the format."""
    cams = [voxelpose_camera_dict(c) for c in rig]
    doc: dict[str, Any] = {sequence: cams} if sequence is not None else {str(i): c for i, c in enumerate(cams)}
    Path(path).write_text(json.dumps(doc, indent=1))


# --- OpenCV FileStorage YAML (EasyMocap intri.yml / extri.yml) -----------------------------------
class _OpenCVLoader(yaml.SafeLoader):
    """PyYAML's safe loader plus OpenCV's ``!!opencv-matrix`` tag. The files are parsed in Python,
    not by ``cv2.FileStorage``, which can crash the process on a corrupted file."""


def _opencv_matrix(loader: yaml.SafeLoader, node: yaml.Node) -> dict[str, Any]:
    return {"__opencv_matrix__": True, **loader.construct_mapping(node, deep=True)}  # type: ignore[arg-type]


_OpenCVLoader.add_constructor("tag:yaml.org,2002:opencv-matrix", _opencv_matrix)


def _read_storage(path: str | Path) -> dict[str, Any]:
    if not Path(path).is_file():
        raise ValueError(f"{path}: cannot be opened as OpenCV FileStorage (no such file)")
    text = Path(path).read_text()
    if text.startswith("%YAML"):  # OpenCV writes "%YAML:1.0" or "%YAML 1.2", which PyYAML rejects
        text = text.split("\n", 1)[1] if "\n" in text else ""
    try:
        doc = yaml.load(text, Loader=_OpenCVLoader)  # noqa: S506 (a SafeLoader subclass)
    except yaml.YAMLError as exc:
        raise ValueError(f"{path}: not valid OpenCV YAML ({str(exc).splitlines()[0]})") from exc
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: expected an OpenCV FileStorage mapping, got {type(doc).__name__}")
    return doc


def _read_names(doc: dict[str, Any], path: str | Path) -> list[str]:
    names = doc.get("names")
    if not isinstance(names, list) or not all(isinstance(n, (str, int)) for n in names):
        raise ValueError(f"{path}: lacks field 'names' (a list of camera names)")
    return [str(n) for n in names]


def _read_mat(doc: dict[str, Any], key: str, path: str | Path) -> np.ndarray:
    if key not in doc:
        raise ValueError(f"{path}: lacks field {key!r}")
    node = doc[key]
    if not (isinstance(node, dict) and node.get("__opencv_matrix__")):
        raise ValueError(f"{path}: field {key!r} is not an OpenCV matrix")
    rows, cols = node.get("rows"), node.get("cols")
    data = _array(node.get("data"), (len(node.get("data") or []),), path, f"field {key!r} data")
    if not (isinstance(rows, int) and isinstance(cols, int) and rows * cols == data.size):
        raise ValueError(f"{path}: field {key!r}: expected rows x cols = {rows} x {cols} values, got {data.size}")
    return data.reshape(rows, cols)


def _read_int(doc: dict[str, Any], key: str, path: str | Path) -> int | None:
    value = doc.get(key)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise ValueError(f"{path}: field {key!r}: expected a number, got {value!r}")
    return int(value)


@names_the_file(paths=2)
def load_opencv_yaml(intri_path: str | Path, extri_path: str | Path, units_per_mm: float = 1e-3) -> CameraRig:
    """EasyMocap-style OpenCV FileStorage pair: ``intri.yml`` with ``names``, ``K_<name>``,
    ``dist_<name>`` (and optional ``H_<name>``, ``W_<name>``) and ``extri.yml`` with ``R_<name>``
    (Rodrigues) or ``Rot_<name>`` (3x3), and ``T_<name>``, OpenCV ``x_cam = R X + T``.

    ``units_per_mm`` is the file's length unit per mm: 1e-3 for metres (EasyMocap's default),
    1.0 for mm. The world frame is taken as is: it must be z-up (check with ``rig_check``)."""
    fi, fe = _read_storage(intri_path), _read_storage(extri_path)
    cameras = []
    for name in _read_names(fi, intri_path):
        K = _read_mat(fi, f"K_{name}", intri_path)
        dist = _read_mat(fi, f"dist_{name}", intri_path).ravel()
        if f"Rot_{name}" in fe:
            R = _read_mat(fe, f"Rot_{name}", extri_path)
        else:
            rvec = _read_mat(fe, f"R_{name}", extri_path)
            if rvec.size != 3:
                raise ValueError(f"{extri_path}: field 'R_{name}': expected 3 Rodrigues values, got {rvec.size}")
            R = np.asarray(cv2.Rodrigues(rvec.reshape(3, 1))[0], dtype=np.float64)
        T = _read_mat(fe, f"T_{name}", extri_path).ravel() / units_per_mm
        w, h = _read_int(fi, f"W_{name}", intri_path), _read_int(fi, f"H_{name}", intri_path)
        size = (w, h) if w is not None and h is not None else None
        cameras.append(_camera(extri_path, f"camera {name!r}", lambda: Camera.from_opencv(
            K, dist.tolist(), R=R, tvec=T, image_size=size, name=name)))
    return CameraRig(tuple(cameras))


def save_opencv_yaml(rig: CameraRig, intri_path: str | Path, extri_path: str | Path,
                     units_per_mm: float = 1e-3) -> None:
    """Writes the EasyMocap pair read by :func:`load_opencv_yaml` (translations in the file's unit)."""
    names = [c.name or str(i) for i, c in enumerate(rig)]
    fi = cv2.FileStorage(str(intri_path), cv2.FILE_STORAGE_WRITE)
    fe = cv2.FileStorage(str(extri_path), cv2.FILE_STORAGE_WRITE)
    for fs in (fi, fe):
        fs.startWriteStruct("names", cv2.FILE_NODE_SEQ)
        for n in names:
            fs.write("", n)
        fs.endWriteStruct()
    for name, cam in zip(names, rig):
        fi.write(f"K_{name}", cam.K)
        fi.write(f"dist_{name}", cam.dist.reshape(1, 5))
        if cam.image_size is not None:
            fi.write(f"W_{name}", int(cam.image_size[0]))
            fi.write(f"H_{name}", int(cam.image_size[1]))
        fe.write(f"R_{name}", cam.rvec.reshape(3, 1))
        fe.write(f"Rot_{name}", np.asarray(cam.R))
        fe.write(f"T_{name}", (cam.tvec * units_per_mm).reshape(3, 1))
    fi.release()
    fe.release()


# --- Pose2Sim TOML ------------------------------------------------------------------------------
@names_the_file()
def load_pose2sim_toml(path: str | Path, units_per_mm: float = 1e-3) -> CameraRig:
    """Pose2Sim calibration TOML: one table per camera with ``name``, ``size`` [W, H], ``matrix``
    (K), ``distortions`` (k1 k2 p1 p2), ``rotation`` (Rodrigues, world->camera), ``translation``
    (OpenCV ``t``, metres by default) and ``fisheye`` (must be false). Tables without ``matrix``
    (e.g. ``[metadata]``) are skipped."""
    import tomllib

    try:
        doc = tomllib.loads(Path(path).read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML ({exc})") from exc
    cameras = []
    for key, c in doc.items():
        if not isinstance(c, dict) or "matrix" not in c:
            continue
        where = f"camera [{key}]"
        if c.get("fisheye", False):
            raise ValueError(f"{path}: {where} field 'fisheye' is true; only the pinhole model is supported")
        K = _array(c["matrix"], (3, 3), path, f"{where} field 'matrix'")
        rvec = _array(_field(c, "rotation", path, where), (3,), path, f"{where} field 'rotation'")
        t = _array(_field(c, "translation", path, where), (3,), path, f"{where} field 'translation'")
        dist = np.asarray(c.get("distortions", [0, 0, 0, 0]), dtype=np.float64).ravel()
        size = (int(round(c["size"][0])), int(round(c["size"][1]))) if "size" in c else None
        cameras.append(_camera(path, where, lambda: Camera.from_opencv(
            K, dist.tolist(), rvec=rvec, tvec=t / units_per_mm, image_size=size, name=str(c.get("name", key)))))
    if not cameras:
        raise ValueError(f"{path}: no camera tables (a table with 'matrix', 'rotation', 'translation')")
    return CameraRig(tuple(cameras))


def save_pose2sim_toml(rig: CameraRig, path: str | Path, units_per_mm: float = 1e-3) -> None:
    """Writes a Pose2Sim calibration TOML read back by :func:`load_pose2sim_toml`. Pose2Sim has
    only k1 k2 p1 p2: a non-zero k3 is rejected rather than dropped."""
    def fmt(values: Any) -> str:
        a = np.asarray(values, dtype=np.float64)
        if a.ndim == 1:
            return "[ " + ", ".join(repr(float(v)) for v in a) + "]"
        return "[ " + ", ".join(fmt(row) for row in a) + "]"

    lines = []
    for i, cam in enumerate(rig):
        if cam.dist[4] != 0:
            raise ValueError(f"rig camera {cam.name or i}: Pose2Sim TOML has no k3, got k3 = {cam.dist[4]}")
        name = cam.name or f"cam_{i + 1:02d}"
        lines += [f"[{name}]", f'name = "{name}"']
        if cam.image_size is not None:
            lines.append(f"size = {fmt(cam.image_size)}")
        lines += [f"matrix = {fmt(cam.K)}",
                  f"distortions = {fmt(cam.dist[:4])}", f"rotation = {fmt(cam.rvec)}",
                  f"translation = {fmt(cam.tvec * units_per_mm)}", "fisheye = false", ""]
    lines += ["[metadata]", "adjusted = false", "error = 0.0", ""]
    Path(path).write_text("\n".join(lines))


# --- any format ---------------------------------------------------------------------------------
#: The rigs packaged with the library, by name: ``load_rig("builtin:shelf")``.
BUILTIN_RIGS = {"shelf": "shelf_rig.json", "campus": "campus_rig.json", "panoptic": "panoptic_160906_hd5.json"}
DATA_DIR = Path(__file__).resolve().parents[1] / "data"
#: The ``format`` values of :func:`load_rig` (``auto``: told apart by content).
RIG_FORMATS = ("auto", "canonical", "panoptic", "voxelpose", "opencv", "pose2sim")


def load_rig(path: str | Path, names: Sequence[str] | None = None,
             image_size: tuple[int, int] | None = None, units_per_mm: float = 1e-3, format: str = "auto") -> CameraRig:
    """Reads a rig: a packaged one by name, or a file in any supported format.

    With ``format="auto"`` the format is told apart by content: a folder with ``intri.yml`` and
    ``extri.yml`` (EasyMocap), ``.toml`` (Pose2Sim), or JSON: canonical (``"format"``), Panoptic
    (``"cameras"``; needs ``names``) or VoxelPose (anything else).

    Args:
        path: ``builtin:<name>`` (:data:`BUILTIN_RIGS`: ``shelf``, ``campus``, ``panoptic``), a file,
            or an EasyMocap folder.
        names: the cameras to take from a Panoptic calibration (e.g. ``["00_03"]``); other
            formats, ignored.
        image_size: the image size of a VoxelPose JSON (optional).
        units_per_mm: the unit of the metre-based formats (Pose2Sim, EasyMocap).
        format: one of :data:`RIG_FORMATS`.

    Returns:
        The rig, in millimetres, world z up.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        ValueError: an unknown built-in name or ``format``, a Panoptic file without ``names``, or
            a file that is not a rig (the message names the file and what is wrong).
    """
    if isinstance(path, str) and path.startswith("builtin:"):
        key = path.split(":", 1)[1]
        if key not in BUILTIN_RIGS:
            raise ValueError(f"path: unknown built-in rig {key!r} (known: {sorted(BUILTIN_RIGS)})")
        return load_rig(DATA_DIR / BUILTIN_RIGS[key])
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"path: {p} does not exist")
    if format not in RIG_FORMATS:
        raise ValueError(f"format: expected one of {RIG_FORMATS}, got {format!r}")
    if format == "auto":
        format = _detect_format(p)
    if format == "canonical":
        return load_canonical(p)
    if format == "panoptic":
        if not names:
            raise ValueError("names: a Panoptic calibration holds many cameras; give the camera names (e.g. 00_03 00_06)")
        return load_panoptic(p, list(names))
    if format == "voxelpose":
        return load_voxelpose_json(p, image_size=image_size)
    if format == "opencv":
        return load_opencv_yaml(p / "intri.yml", p / "extri.yml", units_per_mm)
    return load_pose2sim_toml(p, units_per_mm)


def _detect_format(p: Path) -> str:
    """The format of rig file or folder ``p``, told apart by content (:func:`load_rig`)."""
    if p.is_dir():
        if not ((p / "intri.yml").exists() and (p / "extri.yml").exists()):
            raise ValueError(f"{p}: a rig folder must hold intri.yml and extri.yml")
        return "opencv"
    if p.suffix.lower() == ".toml":
        return "pose2sim"
    if p.suffix.lower() != ".json":
        raise ValueError(f"{p}: unknown rig format (expected .json, .toml or a folder with intri.yml/extri.yml)")
    try:
        doc = json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{p}: not valid JSON ({exc})") from exc
    if isinstance(doc, dict) and "format" in doc:
        return "canonical"
    if isinstance(doc, dict) and "cameras" in doc:
        return "panoptic"
    return "voxelpose"
