"""Made-up ONNX detectors in rtmlib's formats that memorise the keypoints of given images.

No real detector can be downloaded in this project's tests or on its build machine. These build
ONNX models with the inputs and outputs of rtmlib's models, so that they run through rtmlib's own
loading, preprocessing, NMS and decoding (:class:`~.detector.PoseDetector` with local paths)
exactly as a real model would:

* :func:`write_memory_detector`: RTMO (``input`` ``(1, 3, 640, 640)`` float32, the letterboxed BGR
  image; ``dets`` ``(1, N, 5)`` boxes + score and ``keypoints`` ``(1, N, K, 3)`` in input pixels);
* :func:`write_memory_rtmpose`: YOLOX person boxes + RTMPose SimCC, rtmlib's two-stage pair.

Their graphs recognise an image (or a person's crop): the input average-pooled to a thumbnail, the
nearest memorised thumbnail, and what was stored for it. On the memorised images they answer what
they were given; on any other image, the answer of the most similar memorised one. They detect
nothing.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

__all__ = ["RTMO_INPUT_SIZE", "RTMPOSE_INPUT_SIZE", "letterbox_like_rtmo", "write_memory_detector",
           "write_memory_rtmpose"]

RTMO_INPUT_SIZE = 640
_POOL = 40  # 640 / 40 = 16 x 16 thumbnails


def letterbox_like_rtmo(image: np.ndarray, size: int = RTMO_INPUT_SIZE) -> tuple[np.ndarray, float]:
    """rtmlib RTMO's preprocessing: scaled to fit ``size`` x ``size``, top-left, padded with 114;
    returns ``(3, size, size)`` float32 and the scale."""
    import cv2

    ratio = min(size / image.shape[0], size / image.shape[1])
    out = np.full((size, size, 3), 114, dtype=np.uint8)
    resized = cv2.resize(image, (int(image.shape[1] * ratio), int(image.shape[0] * ratio)),
                         interpolation=cv2.INTER_LINEAR)
    out[:resized.shape[0], :resized.shape[1]] = resized
    return out.transpose(2, 0, 1).astype(np.float32), ratio


def _thumbnail(chw: np.ndarray) -> np.ndarray:
    c, h, w = chw.shape
    return chw.reshape(c, h // _POOL, _POOL, w // _POOL, _POOL).mean(axis=(2, 4)).ravel()


def _lookup_model(path: str | Path, name: str, input_shape: list[int], pool: tuple[int, int], thumbs: np.ndarray,
                  tables: dict[str, np.ndarray]) -> Path:
    """An ONNX graph: ``input`` pooled by ``pool``, the nearest row of ``thumbs``, and that row of
    each output table (``tables``: output name -> ``(M, ...)``, given a leading batch axis of 1)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    thumbs = thumbs.astype(np.float32)
    inits = [numpy_helper.from_array(thumbs.T.copy(), "thumbs_t"),
             numpy_helper.from_array((thumbs ** 2).sum(axis=1).astype(np.float32), "thumbs_sq"),
             numpy_helper.from_array(np.array(-2.0, np.float32), "minus_two"),
             numpy_helper.from_array(np.array([1, -1], np.int64), "flat")]
    nodes = [helper.make_node("AveragePool", ["input"], ["pooled"], kernel_shape=list(pool), strides=list(pool)),
             helper.make_node("Reshape", ["pooled", "flat"], ["vec"]),
             helper.make_node("MatMul", ["vec", "thumbs_t"], ["dot"]),
             helper.make_node("Mul", ["dot", "minus_two"], ["dot2"]),
             helper.make_node("Add", ["dot2", "thumbs_sq"], ["dist"]),
             helper.make_node("ArgMin", ["dist"], ["index"], axis=1, keepdims=0)]
    outputs = []
    for out, table in tables.items():
        inits.append(numpy_helper.from_array(table.astype(np.float32), f"{out}_table"))
        nodes.append(helper.make_node("Gather", [f"{out}_table", "index"], [out], axis=0))
        outputs.append(helper.make_tensor_value_info(out, TensorProto.FLOAT, [1, *table.shape[1:]]))
    graph = helper.make_graph(nodes, name, [helper.make_tensor_value_info("input", TensorProto.FLOAT, input_shape)],
                              outputs, inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)],
                              producer_name=f"fastervoxelpose {name}")
    model.ir_version = 8
    onnx.checker.check_model(model)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(model, str(path))
    return path


def _people_array(people: Sequence[np.ndarray]) -> tuple[list[np.ndarray], int, int]:
    counts = {np.asarray(p).shape[1] for p in people if len(p)} or {17}
    if len(counts) != 1:
        raise ValueError(f"people: one keypoint count for every image, got {sorted(counts)}")
    K = counts.pop()
    arrays = [np.asarray(p, dtype=np.float64).reshape(-1, K, 3) for p in people]
    return arrays, K, max(1, max(len(p) for p in arrays))


def _seen(person: np.ndarray) -> np.ndarray:
    return np.isfinite(person).all(axis=1) & (person[:, 2] > 0)


def _boxes(images: Sequence[np.ndarray], people: list[np.ndarray], N: int) -> tuple[np.ndarray, np.ndarray]:
    """Per image the letterboxed thumbnail and ``(N, 5)`` person boxes + score in the 640 input."""
    thumbs, dets = [], np.zeros((len(images), N, 5))
    for i, (image, persons) in enumerate(zip(images, people)):
        chw, ratio = letterbox_like_rtmo(image)
        thumbs.append(_thumbnail(chw))
        for n, person in enumerate(persons):
            seen = _seen(person)
            if seen.any():
                xy = person[seen, :2] * ratio
                dets[i, n] = [*xy.min(axis=0), *xy.max(axis=0), 1.0]
    return np.stack(thumbs), dets


def write_memory_detector(path: str | Path, images: Sequence[np.ndarray], people: Sequence[np.ndarray]) -> Path:
    """Writes the made-up RTMO detector of ``images`` (BGR uint8, any size) and their ``people``.

    Args:
        path: the ``.onnx`` file to write.
        images: the images to recognise.
        people: per image ``(P_i, K, 3)`` keypoints (x, y, score) in that image's pixels; NaN or
            score 0 for a keypoint not seen.

    Returns:
        ``path``.

    Raises:
        ValueError: mismatched lengths or keypoint counts.
    """
    if len(images) != len(people) or not images:
        raise ValueError(f"images, people: expected the same non-zero count, got {len(images)} and {len(people)}")
    arrays, K, N = _people_array(people)
    thumbs, dets = _boxes(images, arrays, N)
    kpts = np.zeros((len(images), N, K, 3))
    for i, (image, persons) in enumerate(zip(images, arrays)):
        ratio = letterbox_like_rtmo(image)[1]
        for n, person in enumerate(persons):
            seen = _seen(person)
            kpts[i, n, :, :2] = np.where(seen[:, None], person[:, :2], 0.0) * ratio
            kpts[i, n, :, 2] = np.where(seen, person[:, 2], 0.0)
    size = RTMO_INPUT_SIZE
    return _lookup_model(path, "made_up_rtmo", [1, 3, size, size], (_POOL, _POOL), thumbs,
                         {"dets": dets, "keypoints": kpts})


#: rtmlib's RTMPose input (W, H) of its HALPE_26 ``balanced`` / ``lightweight`` models.
RTMPOSE_INPUT_SIZE = (192, 256)
_CROP_POOL = 16  # 256 x 192 crops -> 16 x 12 thumbnails


def write_memory_rtmpose(pose_path: str | Path, person_path: str | Path, images: Sequence[np.ndarray],
                         people: Sequence[np.ndarray]) -> tuple[Path, Path]:
    """Writes a made-up two-stage pair in rtmlib's ``rtmpose`` formats: a YOLOX-format person
    detector (``dets`` ``(1, N, 5)``, boxes with NMS done, in the 640 letterboxed input) that finds
    the boxes around each image's ``people``, and an RTMPose-format pose model (input ``(1, 3,
    256, 192)``, the normalised crop; ``simcc_x`` ``(1, K, 384)``, ``simcc_y`` ``(1, K, 512)``, one
    peak per keypoint at twice its input pixel, as RTMPose's SimCC with split ratio 2) that
    recognises each person's crop (cut by rtmlib's own ``bbox_xyxy2cs`` / ``top_down_affine``).

    Returns:
        ``(pose_path, person_path)``.

    Raises:
        ValueError: mismatched lengths or keypoint counts.
    """
    from rtmlib.tools.pose_estimation.pre_processings import (  # type: ignore[import-untyped]
        bbox_xyxy2cs, top_down_affine)

    if len(images) != len(people) or not images:
        raise ValueError(f"images, people: expected the same non-zero count, got {len(images)} and {len(people)}")
    arrays, K, N = _people_array(people)
    frame_thumbs, dets = _boxes(images, arrays, N)
    size = RTMO_INPUT_SIZE
    person = _lookup_model(person_path, "made_up_yolox", [1, 3, size, size], (_POOL, _POOL), frame_thumbs,
                           {"dets": dets})
    w, h = RTMPOSE_INPUT_SIZE
    mean, std = np.array([123.675, 116.28, 103.53]), np.array([58.395, 57.12, 57.375])
    crops, simcc_x, simcc_y = [], [], []
    for i, (image, persons) in enumerate(zip(images, arrays)):
        ratio = letterbox_like_rtmo(image)[1]
        for n, p in enumerate(persons):
            if dets[i, n, 4] <= 0:
                continue
            box = dets[i, n, :4] / ratio  # as rtmlib's YOLOX gives it back
            center, scale = bbox_xyxy2cs(box, padding=1.25)
            crop, scale = top_down_affine((w, h), scale, center, image)
            crops.append(((crop - mean) / std).transpose(2, 0, 1).reshape(3, h // _CROP_POOL, _CROP_POOL,
                                                                          w // _CROP_POOL, _CROP_POOL).mean(axis=(2, 4))
                         .ravel())
            seen = _seen(p)
            local = (np.where(seen[:, None], p[:, :2], 0.0) - center + scale / 2) / scale * np.array([w, h])
            sx, sy = np.zeros((K, 2 * w)), np.zeros((K, 2 * h))
            for k in np.flatnonzero(seen):
                sx[k, int(np.clip(round(2 * local[k, 0]), 0, 2 * w - 1))] = p[k, 2]
                sy[k, int(np.clip(round(2 * local[k, 1]), 0, 2 * h - 1))] = p[k, 2]
            simcc_x.append(sx)
            simcc_y.append(sy)
    pose = _lookup_model(pose_path, "made_up_rtmpose", [1, 3, h, w], (_CROP_POOL, _CROP_POOL), np.stack(crops),
                         {"simcc_x": np.stack(simcc_x), "simcc_y": np.stack(simcc_y)})
    return pose, person
