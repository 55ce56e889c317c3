"""2D person keypoints from images through rtmlib's ONNX models (``pip install
'fastervoxelpose[detect]'``).

Two kinds, as rtmlib ships them:

* ``rtmo``: RTMO, one stage (people and keypoints from one network); rtmlib's ``Body`` RTMO
  models, COCO-17 (body7 training).
* ``rtmpose``: YOLOX person boxes, then RTMPose per box; by default rtmlib's ``BodyWithFeet``
  HALPE_26 models, Pose2Sim's default.

Without ``model`` rtmlib fetches the models of ``mode`` (``lightweight``, ``balanced``,
``performance``) from download.openmmlab.com into its cache the first time; ``model`` (and
``person_model`` for ``rtmpose``) point at local ONNX files instead, and nothing is downloaded.
The skeleton follows the model's keypoint count: 17 -> ``coco17``, 26 -> ``halpe26``, 133
(COCO-WholeBody) -> ``wholebody23`` (its body and feet).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["DETECTOR_KINDS", "DETECTOR_MODES", "PoseDetector", "skeleton_of_keypoints"]

DETECTOR_KINDS = ("rtmo", "rtmpose")
DETECTOR_MODES = ("lightweight", "balanced", "performance")

#: Keypoint count of a model -> (skeleton, how many of the keypoints it keeps).
_SKELETON_OF_COUNT = {17: ("coco17", 17), 26: ("halpe26", 26), 133: ("wholebody23", 23)}


def skeleton_of_keypoints(count: int) -> tuple[str, int]:
    """The skeleton of a model with ``count`` keypoints and how many leading keypoints it keeps.

    Raises:
        ValueError: a count that is none of COCO-17, HALPE_26 or COCO-WholeBody.
    """
    if count not in _SKELETON_OF_COUNT:
        raise ValueError(f"--detector-model: the model gives {count} keypoints; expected 17 (COCO-17), 26 "
                         "(HALPE_26) or 133 (COCO-WholeBody)")
    return _SKELETON_OF_COUNT[count]


def _rtmlib() -> Any:
    try:
        import rtmlib  # type: ignore[import-untyped]
    except ImportError:
        raise ValueError("--videos: 2D detection needs rtmlib, which is not installed (pip install "
                         "'fastervoxelpose[detect]')") from None
    return rtmlib


def _local(path: str | Path | None, option: str) -> str | None:
    if path is None:
        return None
    p = Path(path)
    if not p.is_file():  # rtmlib would take a missing path for a URL and try to download it
        raise FileNotFoundError(f"{option}: {p} is not a file (an ONNX model)")
    return str(p)


class PoseDetector:
    """Per-image people ``(P, J, 3)`` (x, y, score in the image's pixels) in :attr:`skeleton`.

    Args:
        kind: ``"rtmo"`` or ``"rtmpose"`` (see the module docstring).
        model: a local ONNX pose model (RTMO, or RTMPose for ``rtmpose``); None: rtmlib's model of
            ``mode``, downloaded once.
        person_model: for ``rtmpose``, a local YOLOX ONNX person detector (None: rtmlib's).
        mode: rtmlib's model size when downloading.
        device: ``cpu`` or ``cuda`` (onnxruntime's provider).

    Raises:
        ValueError: unknown kind/mode, rtmlib missing, or a model of an unknown keypoint count.
        FileNotFoundError: a model path that is not a file.
    """

    def __init__(self, kind: str = "rtmo", model: str | Path | None = None, person_model: str | Path | None = None,
                 mode: str = "balanced", device: str = "cpu"):
        if kind not in DETECTOR_KINDS:
            raise ValueError(f"--detector: expected one of {DETECTOR_KINDS}, got {kind!r}")
        if mode not in DETECTOR_MODES:
            raise ValueError(f"--detector-mode: expected one of {DETECTOR_MODES}, got {mode!r}")
        if person_model is not None and kind != "rtmpose":
            raise ValueError("--person-model: only used with --detector rtmpose (RTMO finds the people itself)")
        pose_path = _local(model, "--detector-model")
        det_path = _local(person_model, "--person-model")
        rtmlib = _rtmlib()
        self.kind = kind
        if kind == "rtmo":
            spec = rtmlib.Body.RTMO_MODE[mode]
            self._pose = rtmlib.RTMO(pose_path or spec["pose"], model_input_size=spec["pose_input_size"],
                                     backend="onnxruntime", device=device)
            self._boxes = None
        else:
            spec = rtmlib.BodyWithFeet.MODE[mode]
            self._boxes = rtmlib.YOLOX(det_path or spec["det"], model_input_size=spec["det_input_size"],
                                       backend="onnxruntime", device=device)
            self._pose = rtmlib.RTMPose(pose_path or spec["pose"], model_input_size=spec["pose_input_size"],
                                        backend="onnxruntime", device=device)
        self.source = pose_path or spec["pose"]
        count = self._keypoint_count()
        self.skeleton, self._keep = skeleton_of_keypoints(count)

    def _keypoint_count(self) -> int:
        outputs = self._pose.session.get_outputs()
        if self.kind == "rtmo":
            shape = outputs[1].shape  # keypoints (1, N, K, 3)
            value = shape[2] if len(shape) == 4 else None
        else:
            shape = outputs[0].shape  # simcc_x (1, K, W * 2)
            value = shape[1] if len(shape) == 3 else None
        if not isinstance(value, int):
            raise ValueError(f"--detector-model: {self.source}: cannot read the keypoint count from the outputs "
                             f"{[(o.name, o.shape) for o in outputs]}")
        return value

    def __call__(self, image: np.ndarray) -> np.ndarray:
        """People of one ``(H, W, 3)`` BGR uint8 image: ``(P, J, 3)`` float64."""
        if self._boxes is not None:
            boxes = self._boxes(image)
            if len(boxes) == 0:
                return np.zeros((0, self._keep, 3))
            keypoints, scores = self._pose(image, bboxes=boxes)
        else:
            keypoints, scores = self._pose(image)
        keypoints = np.asarray(keypoints, dtype=np.float64).reshape(-1, keypoints.shape[-2], 2)
        scores = np.asarray(scores, dtype=np.float64).reshape(len(keypoints), -1)
        people = np.concatenate([keypoints, scores[..., None]], axis=-1)[:, :self._keep]
        return people[np.any(people[..., 2] > 0, axis=1)]  # rtmlib's "nobody" is one all-zero person
