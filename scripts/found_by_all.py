"""MPJPE of several models on the people that all of them find, on the held-out scenes of
``fastervoxelpose eval --adapt`` (docs/MODEL_ZOO.md, "universal").

MPJPE@500 averages over the people a model finds, so a model that also finds the hard cases
(far from the cameras, occluded) can have the higher MPJPE while being as accurate on the rest.
This compares the models on the same people: for each ground-truth person, the error of the
nearest prediction (valid, any score), counted where every model has one within 500 mm.

    python scripts/found_by_all.py CONFIG SCENES MODEL MODEL...   # MODEL: a shipped name or a .safetensors
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from fastervoxelpose.evaluation.heldout import batches
from fastervoxelpose.training.data import heldout_scenes
from fastervoxelpose.runtime.loading import load_model
from fastervoxelpose.evaluation.metrics import mpjpe_matrix
from fastervoxelpose.training.config import load_config


def nearest_errors(model_spec: str, config: str, scenes: int, seed: int) -> np.ndarray:
    """Per ground-truth person of the scenes, the MPJPE of the nearest valid prediction (inf: none)."""
    model, _ = load_model(model_spec)
    rig, scenes_ds = heldout_scenes(model, load_config(config), scenes, seed, adapt=True)
    errors: list[float] = []
    with torch.no_grad():
        for chunk in batches(scenes_ds, 4):
            out = model(torch.from_numpy(np.stack([s["heatmaps"] for s in chunk])), rig)
            for b, sample in enumerate(chunk):
                n = int(sample["num_people"])
                valid = out.valid[b].numpy()
                err = mpjpe_matrix(out.poses[b].numpy()[valid], np.asarray(sample["poses"])[:n],
                                   np.asarray(sample["visibility"])[:n])
                errors.extend(err.min(0) if len(err) else [np.inf] * n)
    return np.asarray(errors)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("config", help="the rig's config (as for 'fastervoxelpose eval --config')")
    parser.add_argument("scenes", type=int)
    parser.add_argument("models", nargs="+")
    parser.add_argument("--seed", type=int, default=2000003, help="the scenes' seed (eval's default)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    errors = {m: nearest_errors(m, args.config, args.scenes, args.seed) for m in args.models}
    common = np.all([e < 500 for e in errors.values()], axis=0)
    print(f"{args.config}: {common.sum()} of {len(common)} people found by all")
    for name, e in errors.items():
        found = e < 500
        print(f"  {name}: found {100 * found.mean():.1f} %, MPJPE on those {e[found].mean():.1f} mm, "
              f"on the people all find {e[common].mean():.1f} mm")


if __name__ == "__main__":
    main()
