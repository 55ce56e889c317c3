"""The embedding example (examples/embed_in_pytorch.py) runs and returns sensible structures."""

import importlib.util
from pathlib import Path

import numpy as np


EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "embed_in_pytorch.py"


def test_embedding_example_runs():
    spec = importlib.util.spec_from_file_location("embed_in_pytorch", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    result = module.main(steps=2, batch_size=1)
    out = result["output"]
    assert len(result["losses"]) == 2 and all(np.isfinite(result["losses"]))
    assert out.poses.shape == (1, 4, module.JOINTS, 3)
    assert len(result["people"]) == 1 and len(result["people"][0]) == int(out.valid.sum())
