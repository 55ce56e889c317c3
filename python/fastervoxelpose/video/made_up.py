"""A made-up RTMO-format ONNX detector that memorises the keypoints of given images.

No real detector can be downloaded in this project's tests or on its build machine. This builds
an ONNX model with the inputs and outputs of rtmlib's RTMO models (``input`` ``(1, 3, 640, 640)``
float32, the letterboxed BGR image; ``dets`` ``(1, N, 5)`` boxes + score and ``keypoints``
``(1, N, K, 3)`` in input pixels), so that it runs through rtmlib's own loading, preprocessing and
NMS (``PoseDetector(model=PATH)``) exactly as a real model would. Its graph recognises an image:
the input pooled to 16 x 16 (40 x 40 averages), the nearest of the memorised thumbnails, and the
keypoints stored for that image. On the memorised images it answers what it was given; on any
other image, the answer of the most similar memorised one. It detects nothing.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

__all__ = ["RTMO_INPUT_SIZE", "letterbox_like_rtmo", "write_memory_detector"]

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


def write_memory_detector(path: str | Path, images: Sequence[np.ndarray], people: Sequence[np.ndarray]) -> Path:
    """Writes the made-up detector of ``images`` (BGR uint8, any size) and their ``people``.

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
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    if len(images) != len(people) or not images:
        raise ValueError(f"images, people: expected the same non-zero count, got {len(images)} and {len(people)}")
    counts = {np.asarray(p).shape[1] for p in people if len(p)} or {17}
    if len(counts) != 1:
        raise ValueError(f"people: one keypoint count for every image, got {sorted(counts)}")
    K = counts.pop()
    N = max(1, max(len(p) for p in people))
    thumbs, dets, kpts = [], np.zeros((len(images), N, 5), np.float32), np.zeros((len(images), N, K, 3), np.float32)
    for i, (image, persons) in enumerate(zip(images, people)):
        chw, ratio = letterbox_like_rtmo(image)
        thumbs.append(_thumbnail(chw))
        for n, person in enumerate(np.asarray(persons, dtype=np.float64).reshape(-1, K, 3)):
            seen = np.isfinite(person).all(axis=1) & (person[:, 2] > 0)
            if not seen.any():
                continue
            xy = np.where(seen[:, None], person[:, :2], 0.0) * ratio
            kpts[i, n, :, :2] = xy
            kpts[i, n, :, 2] = np.where(seen, person[:, 2], 0.0)
            lo, hi = xy[seen].min(axis=0), xy[seen].max(axis=0)
            dets[i, n] = [lo[0], lo[1], hi[0], hi[1], 1.0]
    table = np.stack(thumbs).astype(np.float32)  # (M, 3 * 16 * 16)
    inits = [numpy_helper.from_array(table.T.copy(), "thumbs_t"),
             numpy_helper.from_array((table ** 2).sum(axis=1).astype(np.float32), "thumbs_sq"),
             numpy_helper.from_array(np.array(-2.0, np.float32), "minus_two"),
             numpy_helper.from_array(np.array([1, -1], np.int64), "flat"),
             numpy_helper.from_array(dets, "dets_table"), numpy_helper.from_array(kpts, "kpts_table")]
    nodes = [helper.make_node("AveragePool", ["input"], ["pooled"], kernel_shape=[_POOL, _POOL], strides=[_POOL, _POOL]),
             helper.make_node("Reshape", ["pooled", "flat"], ["vec"]),
             helper.make_node("MatMul", ["vec", "thumbs_t"], ["dot"]),
             helper.make_node("Mul", ["dot", "minus_two"], ["dot2"]),
             helper.make_node("Add", ["dot2", "thumbs_sq"], ["dist"]),
             helper.make_node("ArgMin", ["dist"], ["index"], axis=1, keepdims=0),
             helper.make_node("Gather", ["dets_table", "index"], ["dets"], axis=0),
             helper.make_node("Gather", ["kpts_table", "index"], ["keypoints"], axis=0)]
    size = RTMO_INPUT_SIZE
    graph = helper.make_graph(
        nodes, "made_up_rtmo",
        [helper.make_tensor_value_info("input", TensorProto.FLOAT, [1, 3, size, size])],
        [helper.make_tensor_value_info("dets", TensorProto.FLOAT, [1, N, 5]),
         helper.make_tensor_value_info("keypoints", TensorProto.FLOAT, [1, N, K, 3])], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)],
                              producer_name="fastervoxelpose made-up RTMO")
    model.ir_version = 8
    onnx.checker.check_model(model)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(model, str(path))
    return path
