"""Shipped models, loadable by name (``docs/MODEL_ZOO.md``).

Each model is ``weights/<name>.safetensors`` (fp16 weights, converted back to float32 on load)
with its :class:`~fastervoxelpose.config.ModelConfig`, the training config and the training
record in the safetensors metadata, and ``weights/<name>.json`` (the same record, readable).
The rig a model was trained for is packaged too: :func:`model_rig`.

>>> from fastervoxelpose.zoo import load_model, model_rig
>>> model = load_model("shelf")            # doctest: +SKIP
>>> out = model(heatmaps, model_rig("shelf"))  # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import save_file

from .cameras import CameraRig
from .geometry import HeatmapGeometry
from .space import Space
from .checkpoints import _METADATA_KEY, FORMAT, load_checkpoint, read_checkpoint_metadata, training_init
from .models import FasterVoxelPose

__all__ = ["WEIGHTS_DIR", "MODELS", "available_models", "load_model", "model_info", "model_rig", "export_model",
           "adapt_to", "load_universal", "lineage", "set_min_score"]

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
#: Shipped model names -> the packaged rig they were trained for ("universal": randomised rigs;
#: its entry is the rig of its validation scenes).
MODELS = {"shelf": "builtin:shelf", "campus": "builtin:campus", "panoptic": "builtin:panoptic",
          "universal": "builtin:shelf"}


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


def adapt_to(model: FasterVoxelPose, space: Space, geometry: HeatmapGeometry | None = None) -> FasterVoxelPose:
    """Points ``model`` at the capture ``space`` regridded to the model's own voxel spacing
    (:func:`~fastervoxelpose.training.data.regrid_space`: the same box, voxel counts rounded to
    multiples of 4) and, when given, at another heatmap ``geometry``. The networks are fully
    convolutional, so the weights stay; only what a voxel and a heatmap pixel mean must match
    training. Returns ``model``."""
    from .training.data import regrid_space

    new = regrid_space(space, [float(v) for v in model.config.space.spacing_mm])
    changes: dict[str, Any] = {"space": new}
    if geometry is not None:
        changes["heatmap_geometry"] = geometry
    model.config = dataclasses.replace(model.config, **changes)
    model._builders.clear()  # cached sampling tables belong to the old space / geometry
    return model


def load_universal(rig: CameraRig, space: Space, heatmap_size: tuple[int, int] = (200, 152),
                   device: str | torch.device = "cpu") -> FasterVoxelPose:
    """The shipped ``universal`` model set up for ``rig`` and the capture ``space``: the space
    regridded to the model's voxel spacing, heatmaps of ``heatmap_size`` (W, H) on the rig's
    images letterboxed into 4 x that size (all cameras must share one image size)."""
    sizes = set(rig.image_sizes)
    if None in sizes or len(sizes) != 1:
        raise ValueError(f"rig: expected cameras that share one known image size, got {sorted(sizes, key=str)}")
    image = sizes.pop()
    assert image is not None
    w, h = (int(v) for v in heatmap_size)
    geometry = HeatmapGeometry.letterbox(image, (4 * w, 4 * h), (w, h))
    return adapt_to(load_model("universal", device), space, geometry)


def model_info(name: str) -> dict[str, Any]:
    """The metadata of a shipped model: ``{"format", "config", "extra"}`` where ``extra`` holds
    the training config, steps, training time and the measured metrics."""
    return read_checkpoint_metadata(_path(name))


def model_rig(name: str) -> CameraRig:
    """The packaged camera rig the model ``name`` was trained for."""
    from .training.data import resolve_rig

    if name not in MODELS:
        raise ValueError(f"name: unknown model {name!r} (shipped: {sorted(MODELS)})")
    return resolve_rig(MODELS[name])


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


def _own_result(results: dict[str, Any], final: Path, where: str) -> dict[str, Any]:
    """The entry of ``results`` (an eval JSON's, keyed by ``--model``) for the weights ``final``:
    the only one, or the one whose path is ``final``."""
    if len(results) == 1:
        return next(iter(results.values()))
    for key, value in results.items():
        if Path(key).resolve() == final.resolve():
            return value
    raise SystemExit(f"--metrics: {where} holds {len(results)} models ({sorted(results)}), none of them {final}")


def main(argv: list[str] | None = None) -> int:
    """``python -m fastervoxelpose.zoo RUN_DIR NAME [--metrics JSON] [--hardware TEXT]``: ships the
    final weights of a training run as ``weights/NAME.safetensors`` + ``NAME.json`` with the
    training time, the hardware, the learning curve and the measured metrics."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m fastervoxelpose.zoo", description=main.__doc__)
    parser.add_argument("run_dir")
    parser.add_argument("name", choices=sorted(MODELS))
    parser.add_argument("--metrics", help="JSON written by 'fastervoxelpose eval --json'")
    parser.add_argument("--hardware", default="", help="where it was trained, e.g. '1 core of a Xeon (AMX)'")
    parser.add_argument("--command", default="", help="the training command, recorded verbatim")
    parser.add_argument("--rig-metrics", action="append", default=[], metavar="RIG=JSON",
                        help="'fastervoxelpose eval --json' results on another rig, stored under extra.rig_results.RIG "
                             "(repeatable; for the 'universal' model)")
    parser.add_argument("--out-dir", default=str(WEIGHTS_DIR))
    args = parser.parse_args(argv)
    run_dir = Path(args.run_dir)
    final = run_dir / "final.safetensors"
    if not final.exists():
        raise SystemExit(f"run_dir: {final} does not exist")
    trained = read_checkpoint_metadata(final)["extra"]
    extra: dict[str, Any] = {"hardware": args.hardware, "command": args.command,
                             "training_seconds": trained.get("elapsed_s"), "steps": trained.get("step")}
    if trained.get("soup_of"):  # `fastervoxelpose average`: the members' records and curves
        extra["soup_of"] = trained["soup_of"]
        extra["learning_curve"] = {"members": [_learning_curve(Path(m["from"]).parent) for m in trained["soup_of"]]}
    else:
        extra["learning_curve"] = _learning_curve(run_dir)
    # the record taken when training read its start (newer runs), else read now, before writing:
    # the run may have continued the very model it replaces
    start = trained.get("init") or lineage(training_init(trained))
    if start:
        extra["init"] = start
    if args.metrics:
        doc = json.loads(Path(args.metrics).read_text())
        extra["metrics"] = {"data": doc.get("data"), "scenes": doc.get("scenes"), "seed": doc.get("seed"),
                            "clean": doc.get("clean"), **_own_result(doc["results"], final, args.metrics)}
    for item in args.rig_metrics:
        rig, sep, file = item.partition("=")
        if not sep:
            raise SystemExit(f"--rig-metrics: expected RIG=JSON, got {item!r}")
        doc = json.loads(Path(file).read_text())
        extra.setdefault("rig_results", {})[rig] = {"scenes": doc.get("scenes"), "seed": doc.get("seed"),
                                                    "results": doc["results"]}
    path = export_model(final, args.name, extra, args.out_dir)
    print(f"{path} ({path.stat().st_size / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
