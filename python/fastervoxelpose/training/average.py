"""``fastervoxelpose average``: the mean of the final weights of training runs that continued the
same weights with different seeds (a "model soup", Wortsman et al. 2022).

Runs fine-tuned from one starting point stay in one basin of the loss, so their mean is a model
of its own, usually better than each member, at the inference cost of one. The members must have
the same network (``ModelConfig``) and the same ``model.init``; anything else is refused, because
the mean of unrelated weights is not a model.

    fastervoxelpose average --output out/train/universal_soup out/train/universal_xl out/train/universal_xl_b

writes ``<output>/final.safetensors``, a checkpoint like a run's: ``step`` and ``elapsed_s`` are
the members' sums (the compute it cost), ``training_config`` the first member's, and ``soup_of``
lists each member's final weights, steps, training time and seed. ``fastervoxelpose ship``
ships it like a run (its learning curve: the members').
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Sequence

import torch

from ..io.checkpoints import load_checkpoint, read_checkpoint_metadata, save_checkpoint, training_init

__all__ = ["average_runs"]

log = logging.getLogger(__name__)


def average_runs(run_dirs: Sequence[str | Path], output: str | Path) -> Path:
    """Writes the mean of the runs' ``final.safetensors`` to ``<output>/final.safetensors``.

    Floating-point tensors (weights and BatchNorm running statistics) are averaged; integer ones
    (BatchNorm's ``num_batches_tracked``, unused in eval mode) take the largest value.

    Raises:
        ValueError: fewer than two runs, a run without final weights, or members whose networks
            or starting weights differ.
    """
    if len(run_dirs) < 2:
        raise ValueError(f"runs: expected at least two run folders, got {len(run_dirs)}")
    finals = [Path(d) / "final.safetensors" for d in run_dirs]
    for path in finals:
        if not path.is_file():
            raise ValueError(f"runs: {path.parent} has no final.safetensors (is the run finished?)")
    docs = [read_checkpoint_metadata(p) for p in finals]
    for path, doc in zip(finals[1:], docs[1:]):
        if doc["config"] != docs[0]["config"]:
            raise ValueError(f"runs: {path.parent} has another network (ModelConfig) than {finals[0].parent}")
        if training_init(doc["extra"]) != training_init(docs[0]["extra"]):
            raise ValueError(f"runs: {path.parent} started from {training_init(doc['extra'])!r}, {finals[0].parent} "
                             f"from {training_init(docs[0]['extra'])!r}: only runs from the same weights can be averaged")
    model = load_checkpoint(finals[0])
    states = [model.state_dict()] + [load_checkpoint(p).state_dict() for p in finals[1:]]
    mean = {}
    for key, first in states[0].items():
        stacked = torch.stack([s[key] for s in states])
        mean[key] = stacked.mean(0) if first.is_floating_point() else stacked.amax(0)
    model.load_state_dict(mean)
    members = [{"from": str(p.resolve()), "steps": d["extra"].get("step"), "training_seconds": d["extra"].get("elapsed_s"),
                "seed": (d["extra"].get("training_config") or {}).get("seed")} for p, d in zip(finals, docs)]
    first = docs[0]["extra"]
    extra = {"step": sum(int(m["steps"] or 0) for m in members),
             "elapsed_s": sum(float(m["training_seconds"] or 0.0) for m in members),
             "training_config": first.get("training_config"), "soup_of": members,
             **{k: first[k] for k in ("device", "bf16", "threads") if k in first}}
    out = Path(output)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "final.safetensors"
    tmp = out / "final.safetensors.tmp"
    save_checkpoint(model, tmp, extra)
    tmp.replace(path)
    log.info("%s: the mean of %d runs (%d steps together)", path, len(members), extra["step"])
    return path


