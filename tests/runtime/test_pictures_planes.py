"""The planes picture draws the planes the model computed (``keep_planes=True``): the same planes
a VolumeBuilder rebuilds from the frame's heatmaps and the output's roots and boxes (what the
pictures drew before), for the torch model and the ONNX networks; the default output holds none."""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytest.importorskip("matplotlib")

from fastervoxelpose.io.results import FrameResult  # noqa: E402
from fastervoxelpose.io.sources import FrameInput  # noqa: E402
from fastervoxelpose.rigs.formats import load_rig  # noqa: E402
from fastervoxelpose.runtime.pipeline import run_inference  # noqa: E402
from fastervoxelpose.video.pictures import frame_pictures  # noqa: E402
from fastervoxelpose.volume import VolumeBuilder  # noqa: E402

from test_onnx import scene_heatmaps, small_model  # noqa: E402


def rebuilt_planes(model, rig, heatmaps: np.ndarray, out, valid: np.ndarray) -> np.ndarray:
    """The pictures' former way: a VolumeBuilder on the frame's heatmaps."""
    cfg = model.config
    roots, boxes = np.asarray(out.roots[0])[valid], np.asarray(out.boxes[0])[valid]
    builder = VolumeBuilder(rig, cfg.space, cfg.heatmap_geometry, aggregation=cfg.aggregation)
    return builder.person_planes(heatmaps, roots, boxes, cube_size_mm=cfg.cube_size_mm, cube_voxels=cfg.cube_voxels,
                                 clip_to_space=cfg.clip_cubes_to_space)


def check_planes(model, rig, heatmaps: np.ndarray, out) -> None:
    valid = np.asarray(out.valid[0])
    assert valid.any()
    expected = rebuilt_planes(model, rig, heatmaps, out, valid)
    planes, origins = np.asarray(out.person_planes[0]), np.asarray(out.cube_origins[0])
    assert planes.shape == (model.config.max_people, 3, model.config.num_joints, *(2 * (model.config.cube_voxels,)))
    np.testing.assert_allclose(planes[valid], np.asarray(expected.planes), rtol=0, atol=1e-6)
    np.testing.assert_allclose(origins[valid], expected.origins, rtol=0, atol=1e-3)
    assert out.cube_spacing_mm == pytest.approx(expected.spacing_mm)
    assert not planes[~valid].any()


def test_the_torch_model_keeps_the_planes_its_joint_network_saw():
    model, rig = small_model(), load_rig("builtin:shelf")
    heatmaps = scene_heatmaps(model, rig, 1)
    with torch.no_grad():
        plain = model(torch.from_numpy(heatmaps), rig)
        out = model(torch.from_numpy(heatmaps), rig, keep_planes=True)
    assert plain.person_planes is None and plain.cube_origins is None and plain.cube_spacing_mm is None
    assert torch.equal(out.poses, plain.poses)
    check_planes(model, rig, heatmaps[0], type(out)(**{k: (v.numpy() if isinstance(v, torch.Tensor) else v)
                                                       for k, v in vars(out).items()}))


def test_the_onnx_model_keeps_the_same_planes(tmp_path):
    pytest.importorskip("onnxruntime")
    from fastervoxelpose.runtime.export import export_onnx
    from fastervoxelpose.runtime.onnx import OnnxModel

    model, rig = small_model(), load_rig("builtin:shelf")
    export_onnx(model, tmp_path / "onnx")
    onnx_model = OnnxModel(tmp_path / "onnx", threads=1)
    heatmaps = scene_heatmaps(model, rig, 1)
    assert onnx_model(heatmaps, rig).person_planes is None
    out = onnx_model(heatmaps, rig, keep_planes=True)
    check_planes(model, rig, heatmaps[0], out)
    with torch.no_grad():
        ref = model(torch.from_numpy(heatmaps), rig, keep_planes=True)
    np.testing.assert_allclose(out.person_planes, ref.person_planes.numpy(), rtol=0, atol=1e-6)


def test_pictures_come_from_a_run_that_keeps_the_planes(tmp_path):
    model, rig = small_model(), load_rig("builtin:shelf")
    heatmaps = scene_heatmaps(model, rig, 1)
    results: list[tuple[FrameResult, FrameInput]] = []
    frames = [FrameInput(0, heatmaps[0])]
    run_inference(model, rig, frames, lambda r, item: results.append((r, item)), track=False, refine="none",
                  keep_planes=True)
    (result, item), = results
    assert result.output.person_planes is not None
    paths = frame_pictures(model, rig, item, result, tmp_path / "pics")
    assert sorted(p.name for p in paths) == ["frame_000000_3d.png", "frame_000000_bev.png", "frame_000000_planes.png",
                                             "frame_000000_views.png"]
    results.clear()
    run_inference(model, rig, frames, lambda r, item: results.append((r, item)), track=False, refine="none")
    with pytest.raises(ValueError, match="keep_planes=True"):
        frame_pictures(model, rig, results[0][1], results[0][0], tmp_path / "pics2")
