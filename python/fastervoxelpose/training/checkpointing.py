"""Atomic training checkpoints.

A checkpoint is a folder ``<run>/checkpoints/step-XXXXXXXX/`` holding

* ``model.safetensors``: the weights and the model config (:func:`fastervoxelpose.io.checkpoints.save_checkpoint`,
  loadable on its own with :func:`~fastervoxelpose.io.checkpoints.load_checkpoint`);
* ``optimizer.pt``: the optimizers' state dicts and the torch RNG state;
* ``meta.json``: step, elapsed training time, the training config, the last losses.

It is written into ``step-XXXXXXXX.tmp-<pid>`` and renamed into place (a POSIX rename is atomic),
so a folder without the ``.tmp`` suffix is always complete: a run killed mid-write leaves only a
temporary folder, which the next save or resume removes. ``latest.json`` names the newest one.
"""

from __future__ import annotations

import json
import logging
import os
import pickle
import re
import shutil
from pathlib import Path
from typing import Any, Mapping

import torch

from ..io.checkpoints import load_checkpoint, save_checkpoint
from ..models import FasterVoxelPose

__all__ = ["save_training_checkpoint", "latest_checkpoint", "load_training_checkpoint", "list_checkpoints"]

log = logging.getLogger(__name__)
_NAME = re.compile(r"^step-(\d{8})$")


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def list_checkpoints(run_dir: str | Path) -> list[tuple[int, Path]]:
    """Complete checkpoints ``[(step, folder)]``, oldest first."""
    root = Path(run_dir) / "checkpoints"
    if not root.is_dir():
        return []
    out = []
    for p in root.iterdir():
        m = _NAME.match(p.name)
        if m and p.is_dir() and (p / "meta.json").exists():
            out.append((int(m.group(1)), p))
    return sorted(out)


def latest_checkpoint(run_dir: str | Path) -> Path | None:
    """The checkpoint ``latest.json`` names (the last one written); the newest complete one, with
    a warning, when ``latest.json`` is missing, unreadable or names a folder that is gone."""
    found = list_checkpoints(run_dir)
    pointer = Path(run_dir) / "checkpoints" / "latest.json"
    if pointer.exists():
        try:
            named = json.loads(pointer.read_text())["path"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            log.warning("%s: unreadable (%s); using the newest complete checkpoint", pointer, exc)
        else:
            for _, folder in found:
                if folder.name == named:
                    return folder
            log.warning("%s names %r, which is not a complete checkpoint; using the newest complete one",
                        pointer, named)
    return found[-1][1] if found else None


def save_training_checkpoint(run_dir: str | Path, step: int, model: FasterVoxelPose,
                             optimizers: Mapping[str, torch.optim.Optimizer], meta: Mapping[str, Any],
                             keep: int = 2) -> Path:
    """Writes the checkpoint of ``step`` atomically and keeps the ``keep`` newest."""
    root = Path(run_dir) / "checkpoints"
    root.mkdir(parents=True, exist_ok=True)
    for stale in root.glob("*.tmp-*"):
        shutil.rmtree(stale, ignore_errors=True)
    final = root / f"step-{step:08d}"
    tmp = root / f"{final.name}.tmp-{os.getpid()}"
    tmp.mkdir()
    save_checkpoint(model, tmp / "model.safetensors", extra={"step": step})
    torch.save({"optimizers": {k: o.state_dict() for k, o in optimizers.items()},
                "torch_rng": torch.get_rng_state()}, tmp / "optimizer.pt")
    (tmp / "meta.json").write_text(json.dumps({"step": step, **meta}, indent=1, default=str))
    for f in tmp.iterdir():
        _fsync(f)
    _fsync(tmp)
    if final.exists():  # a checkpoint of the same step from an earlier attempt
        shutil.rmtree(final)
    os.rename(tmp, final)
    _fsync(root)
    pointer = root / f"latest.json.tmp-{os.getpid()}"
    pointer.write_text(json.dumps({"step": step, "path": final.name}))
    os.replace(pointer, root / "latest.json")
    for _, old in list_checkpoints(run_dir)[:-keep]:
        shutil.rmtree(old, ignore_errors=True)
    log.debug("checkpoint %s", final)
    return final


def load_training_checkpoint(folder: str | Path, model: FasterVoxelPose,
                             optimizers: Mapping[str, torch.optim.Optimizer]) -> dict[str, Any]:
    """Restores weights, optimizer states and the RNG from ``folder``; returns its meta."""
    folder = Path(folder)
    try:
        meta = json.loads((folder / "meta.json").read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{folder}: unreadable checkpoint meta.json ({exc})") from exc
    saved = load_checkpoint(folder / "model.safetensors")
    if saved.config != model.config:
        raise ValueError(f"{folder}: the checkpoint's model config differs from the training config's")
    device = next(model.parameters()).device
    model.load_state_dict({k: v.to(device) for k, v in saved.state_dict().items()})
    try:
        state = torch.load(folder / "optimizer.pt", map_location=device, weights_only=True)
    except (OSError, RuntimeError, EOFError, ValueError, pickle.UnpicklingError) as exc:
        raise ValueError(f"{folder}: unreadable optimizer.pt ({exc})") from exc
    for name, opt in optimizers.items():
        if name not in state["optimizers"]:
            raise ValueError(f"{folder}: optimizer.pt lacks the optimizer {name!r}")
        opt.load_state_dict(state["optimizers"][name])
    torch.set_rng_state(state["torch_rng"].cpu())
    return meta
