"""Shipped models, loadable by name (``docs/MODEL_ZOO.md``).

Each model is ``weights/<name>.safetensors`` (fp16 weights, converted back to float32 on load)
with its :class:`~fastervoxelpose.core.config.ModelConfig`, the training config and the training
record in the safetensors metadata, and ``weights/<name>.json`` (the same record, readable).
The rig a model was trained for is packaged too: :func:`model_rig`.

>>> from fastervoxelpose.runtime.zoo import load_model, model_rig
>>> model = load_model("shelf")            # doctest: +SKIP
>>> out = model(heatmaps, model_rig("shelf"))  # doctest: +SKIP
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import save_file

from ..core.cameras import CameraRig
from ..core.geometry import HeatmapGeometry
from ..core.space import Space
from ..io.checkpoints import _METADATA_KEY, FORMAT, load_checkpoint, read_checkpoint_metadata, training_init
from ..models import FasterVoxelPose
from ..rigs.formats import load_rig

__all__ = ["WEIGHTS_DIR", "MODELS", "available_models", "load_model", "model_info", "model_rig", "export_model",
           "load_universal", "lineage", "set_min_score"]

WEIGHTS_DIR = Path(__file__).resolve().parents[1] / "weights"
#: Shipped model names -> the packaged rig they were trained for ("universal" and its CPU-sized
#: family "universal_cpu": randomised rigs; their entry is the rig of their validation scenes).
MODELS = {"shelf": "builtin:shelf", "campus": "builtin:campus", "panoptic": "builtin:panoptic",
          "universal": "builtin:shelf", "universal_cpu": "builtin:shelf"}


def available_models() -> list[str]:
    """Names whose weights are installed."""
    return sorted(n for n in MODELS if (WEIGHTS_DIR / f"{n}.safetensors").exists())


def _path(name: str) -> Path:
    if name not in MODELS:
        raise ValueError(f"name: unknown model {name!r} (shipped: {sorted(MODELS)})")
    path = WEIGHTS_DIR / f"{name}.safetensors"
    if not path.exists():
        raise FileNotFoundError(f"name: the weights of {name!r} are not installed ({path})")
    return path


def load_model(name: str, device: str | torch.device = "cpu") -> FasterVoxelPose:
    """The shipped model ``name`` (``"shelf"``, ``"campus"``, ``"panoptic"``, ``"universal"``) in
    eval mode. ``universal`` comes set up for the Shelf rig; :func:`load_universal` sets it up for
    another rig and space."""
    path = _path(name)
    model = load_checkpoint(path, map_location=device)
    setattr(model, "zoo_path", path)
    return model


def load_universal(rig: CameraRig, space: Space, heatmap_size: tuple[int, int] = (200, 152),
                   device: str | torch.device = "cpu") -> FasterVoxelPose:
    """The shipped ``universal`` model set up for ``rig`` and the capture ``space``: the space
    regridded to the model's voxel spacing, heatmaps of ``heatmap_size`` (W, H) on the rig's
    images letterboxed into the backbone stride x that size (all cameras must share one image size)."""
    model = load_model("universal", device)
    heatmaps = HeatmapGeometry.letterbox(model.config.heatmap_geometry.image_size, heatmap_size=heatmap_size)
    return model.adapt(space, heatmaps.for_rig(rig), regrid=True)


def model_info(name: str) -> dict[str, Any]:
    """The metadata of a shipped model: ``{"format", "config", "extra"}`` where ``extra`` holds
    the training config, steps, training time and the measured metrics."""
    return read_checkpoint_metadata(_path(name))


def model_rig(name: str) -> CameraRig:
    """The packaged camera rig the model ``name`` was trained for."""

    if name not in MODELS:
        raise ValueError(f"name: unknown model {name!r} (shipped: {sorted(MODELS)})")
    return load_rig(MODELS[name])


def export_model(checkpoint: str | Path, name: str, extra: dict[str, Any] | None = None,
                 out_dir: str | Path = WEIGHTS_DIR, half: bool = True) -> Path:
    """Writes a training checkpoint as a shipped model: ``<out_dir>/<name>.safetensors`` (fp16
    floating-point tensors with ``half``) and ``<name>.json``, merging ``extra`` into the
    metadata."""
    model = load_checkpoint(checkpoint)
    doc = read_checkpoint_metadata(checkpoint)
    doc["extra"] = {**doc.get("extra", {}), **(extra or {}), "name": name, "stored_dtype": "float16" if half else "float32"}
    state = {}
    for k, v in model.state_dict().items():
        v = v.detach().cpu().contiguous()
        state[k] = v.half() if (half and v.is_floating_point()) else v
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}.safetensors"
    tmp = path.with_suffix(".tmp")
    save_file(state, str(tmp), metadata={_METADATA_KEY: json.dumps({**doc, "format": FORMAT})})
    tmp.replace(path)
    path.chmod(0o644)  # safetensors writes 0600; installed package data must be readable
    (out / f"{name}.json").write_text(json.dumps(doc, indent=1, default=str))
    return path


def set_min_score(name: str, min_score: float, record: dict[str, Any], out_dir: str | Path = WEIGHTS_DIR) -> Path:
    """Stores a shipped model's default ``min_score`` (``config.min_score``) and how it was chosen
    (``extra.min_score_choice``, e.g. ``scripts/choose_min_score.py``'s curves) in its metadata
    and record; the weights are copied unchanged. Returns the path."""
    from safetensors.torch import load_file

    path = Path(out_dir) / f"{name}.safetensors"
    if not path.exists():
        raise FileNotFoundError(f"name: the weights of {name!r} are not installed ({path})")
    doc = read_checkpoint_metadata(path)
    doc["config"]["min_score"] = float(min_score)
    doc["extra"]["min_score_choice"] = record
    state = load_file(str(path))
    tmp = path.with_suffix(".tmp")
    save_file(state, str(tmp), metadata={_METADATA_KEY: json.dumps({**doc, "format": FORMAT})})
    tmp.replace(path)
    path.chmod(0o644)
    (Path(out_dir) / f"{name}.json").write_text(json.dumps(doc, indent=1, default=str))
    return path


def lineage(init: str | None, _depth: int = 0) -> dict[str, Any] | None:
    """The record of the weights a training run started from (its ``model.init``: a shipped
    model name or a checkpoint path): their steps, training time, command and hardware, and in
    ``init`` what they in turn started from. None for a run from scratch or an unknown start."""
    if not init or _depth > 16:
        return None
    if init in available_models():
        extra = model_info(init)["extra"]
    elif Path(init).is_file():
        extra = read_checkpoint_metadata(init).get("extra", {})
    else:
        return None
    record: dict[str, Any] = {"from": init, "steps": extra.get("steps", extra.get("step")),
                              "training_seconds": extra.get("training_seconds", extra.get("elapsed_s"))}
    record.update({k: extra[k] for k in ("command", "hardware") if extra.get(k)})
    parent = extra.get("init") or lineage(training_init(extra), _depth + 1)
    if parent:
        record["init"] = parent
    return record


def _learning_curve(run_dir: Path) -> dict[str, list]:
    """The validation rows and every 10th-logged training loss of a run's CSV logs."""
    import csv

    curve: dict[str, list] = {"val": [], "train": []}
    for name, key in (("val.csv", "val"), ("train.csv", "train")):
        path = run_dir / name
        if path.exists():
            with open(path, newline="") as f:
                rows = list(csv.DictReader(f))
            curve[key] = rows[::10] if key == "train" else rows
    return curve
