"""Loading a model to run: a shipped name or a checkpoint for torch (:func:`load_model`), an
exported folder for onnxruntime (:func:`load_onnx_model`), and pointing it at a rig's images
(:func:`rig_geometry`, :func:`adapt_model`)."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from ..core.cameras import CameraRig
from ..core.geometry import HeatmapGeometry
from ..core.space import Space
from ..models import FasterVoxelPose
from .onnx import OnnxModel

#: What :func:`~fastervoxelpose.runtime.inference.run_inference` and the sources take: the torch
#: model, or the exported networks in onnxruntime (:class:`~fastervoxelpose.runtime.onnx.OnnxModel`).
InferenceModel = FasterVoxelPose | OnnxModel


# --- the model ------------------------------------------------------------------------------------
def checkpoint_path(spec: str) -> tuple[Path, str]:
    """The checkpoint file of ``spec`` (a shipped model name or a checkpoint path) and a
    description of where it came from."""
    from .zoo import MODELS, WEIGHTS_DIR, available_models

    if spec in MODELS:
        if spec not in available_models():
            raise FileNotFoundError(f"spec: the shipped model {spec!r} is not installed "
                                    f"(installed: {available_models() or 'none'}); pass a checkpoint path")
        return WEIGHTS_DIR / f"{spec}.safetensors", f"shipped model {spec!r}"
    path = Path(spec)
    if not path.exists():
        raise FileNotFoundError(f"spec: {spec!r} is neither a shipped model name ({sorted(MODELS)}) nor a file")
    return path, f"checkpoint {path}"


def load_model(spec: str, device: str = "cpu") -> tuple[FasterVoxelPose, str]:
    """``spec`` is a shipped model name (``fastervoxelpose.runtime.zoo``) or a checkpoint path; returns the
    model in eval mode and a description of where it came from."""
    from ..io.checkpoints import load_checkpoint
    from .zoo import MODELS
    from .zoo import load_model as zoo_load

    path, origin = checkpoint_path(spec)
    if spec in MODELS:
        return zoo_load(spec, device).eval(), origin
    return load_checkpoint(path, map_location=device).eval(), origin


#: The files of a ``fastervoxelpose export onnx`` folder.
ONNX_FILES = ("config.json", "birds_eye.onnx", "height.onnx", "plane.onnx", "weight.onnx")


def onnx_providers(device: str) -> list[Any]:
    """onnxruntime execution providers for a torch-style ``device`` (``cpu``, ``cuda``, ``cuda:N``);
    a ValueError when onnxruntime is not installed or lacks the device's provider."""
    import importlib.util

    if importlib.util.find_spec("onnxruntime") is None:
        raise ValueError("load_onnx_model: needs onnxruntime, which is not installed (pip install onnxruntime, "
                         "or pip install 'fastervoxelpose[onnx]'; onnxruntime-gpu for --device cuda)")
    import onnxruntime as ort  # type: ignore[import-untyped]

    if device == "cpu":
        return ["CPUExecutionProvider"]
    m = re.fullmatch(r"cuda(?::(\d+))?", device)
    if m is None:
        raise ValueError(f"device: with the ONNX backend expected cpu, cuda or cuda:N, got {device!r}")
    available = ort.get_available_providers()
    if "CUDAExecutionProvider" not in available:
        raise ValueError(f"device: {device} with the ONNX backend needs onnxruntime's CUDAExecutionProvider "
                         f"(pip install onnxruntime-gpu in place of onnxruntime); this onnxruntime "
                         f"{ort.__version__} has {available}")
    return [("CUDAExecutionProvider", {"device_id": int(m.group(1) or 0)}), "CPUExecutionProvider"]


def _short(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def load_onnx_model(folder: str | Path, model: str | None = None, device: str = "cpu",
                    threads: int = 0) -> tuple[OnnxModel, str]:
    """The networks of a ``fastervoxelpose export onnx`` ``folder`` in onnxruntime, on ``device``
    (see :func:`onnx_providers`) with ``threads`` intra-op threads (0: onnxruntime's default).
    With ``model`` (a shipped name or checkpoint), the export's :class:`ModelConfig` must equal
    that checkpoint's (read from its metadata, no weights loaded). Returns the model and a
    description of where it came from."""
    from ..core.config import ModelConfig
    from ..io.checkpoints import read_checkpoint_metadata

    providers = onnx_providers(device)  # first: onnxruntime installed, the device usable
    import onnxruntime as ort

    root = Path(folder)
    if not root.is_dir():
        raise ValueError(f"folder: expected a folder written by 'fastervoxelpose export onnx', got {str(root)!r}, "
                         f"which {'is not a folder' if root.exists() else 'does not exist'}")
    missing = [name for name in ONNX_FILES if not (root / name).is_file()]
    if missing:
        raise ValueError(f"folder: {root} is not a 'fastervoxelpose export onnx' folder: expected {list(ONNX_FILES)}, "
                         f"it lacks {missing} (write one with: fastervoxelpose export onnx --model NAME --out DIR)")
    try:
        exported = ModelConfig.from_dict(json.loads((root / "config.json").read_text()))
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"folder: {root / 'config.json'} does not describe a model ({type(exc).__name__}: {exc})"
                         ) from exc
    if model is not None:
        path, origin = checkpoint_path(model)
        expected = ModelConfig.from_dict(read_checkpoint_metadata(path)["config"])
        if expected != exported:
            a, b = expected.to_dict(), exported.to_dict()
            keys = sorted((k for k in a if a[k] != b.get(k)), key=lambda k: k not in ("num_joints", "skeleton"))
            diff = ", ".join(f"{k} {_short(a[k])} (model) vs {_short(b.get(k))} (folder)" for k in keys[:4])
            more = f" and {len(keys) - 4} more fields" if len(keys) > 4 else ""
            raise ValueError(f"folder: {root} was exported from another model than {model!r} (model) ({origin}): "
                             f"{diff}{more}")
    onnx_model = OnnxModel(root, threads=threads, providers=providers)
    return onnx_model, f"ONNX export {root} (onnxruntime {ort.__version__}, {device})"


def rig_geometry(model: InferenceModel, rig: CameraRig) -> HeatmapGeometry:
    """The model's heatmap geometry for ``rig``'s images (:meth:`HeatmapGeometry.for_rig`)."""
    return model.config.heatmap_geometry.for_rig(rig)


def adapt_model(model: InferenceModel, geometry: HeatmapGeometry | None = None, space: Space | None = None,
                min_score: float | None = None) -> InferenceModel:
    """``model.adapt(space, geometry, min_score)`` for the torch model or the :class:`OnnxModel`
    (:meth:`fastervoxelpose.models.FasterVoxelPose.adapt`), for inputs made for this model: the
    geometry must keep the model's heatmap size. Returns ``model``.

    Raises:
        ValueError: ``geometry`` has another heatmap size than the model's.
    """
    expected = model.config.heatmap_geometry.heatmap_size
    if geometry is not None and tuple(geometry.heatmap_size) != tuple(expected):
        raise ValueError(f"heatmap geometry: the model expects heatmaps {expected} (W, H), got {geometry.heatmap_size}")
    return model.adapt(space=space, geometry=geometry, min_score=min_score)
