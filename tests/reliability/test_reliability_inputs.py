"""Reliability, bad input: property-based (hypothesis) runs over the public Python API.

Every call either returns a result of the documented shape and range or raises ``ValueError``
whose message starts with the argument's name; no other exception, no crash. Runs are
derandomized (the same examples every run) and bounded by ``max_examples``; the counts are in
docs/RELIABILITY.md."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fastervoxelpose import Camera, CameraRig, HeatmapGeometry, Space, VolumeBuilder
from fastervoxelpose.core.config import ModelConfig
from fastervoxelpose.models import FasterVoxelPose

from conftest import look_at, random_rig


def bounded(examples: int):  # type: ignore[no-untyped-def]
    return settings(max_examples=examples, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


NASTY = st.one_of(st.floats(-1e4, 1e4), st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -1.0, 1e300, -1e300]))
V, W, H, J = 3, 12, 10, 3


def names_argument(exc: ValueError, *names: str) -> None:
    text = str(exc)
    assert re.match(r"^(%s)(\[\d+\])?[.:]" % "|".join(re.escape(n) for n in names), text), text
    assert any(w in text for w in ("expected", "got", "needs", "ambiguous")), text


@pytest.fixture(scope="module")
def builders() -> dict[str, VolumeBuilder]:
    rig = random_rig(np.random.default_rng(7), V, np.array([0.0, 0.0, 900.0]))
    geometry = HeatmapGeometry.resize((640, 480), (W, H))
    space = Space((3000, 3000, 2000), (0, 0, 900), (5, 6, 4))
    return {b: VolumeBuilder(rig, space, geometry, backend=b) for b in ("rust", "torch")}  # type: ignore[misc]


def _heatmaps(views: int, h: int, w: int, joints: int, last: bool, dtype: str, poison: float | None,
              torch_input: bool, strided: bool, seed: int) -> np.ndarray | torch.Tensor:
    rng = np.random.default_rng(seed)
    shape = (views, h, w, joints) if last else (views, joints, h, w)
    data = rng.uniform(0, 1.2, (*shape[:-1], shape[-1] * (2 if strided else 1)))
    if strided:
        data = data[..., ::2]
    data = data.astype(dtype)
    if poison is not None and data.size and data.dtype.kind == "f":
        data[(slice(None),) + tuple(s // 2 for s in data.shape[1:])] = poison  # the middle is sampled
    return torch.from_numpy(np.array(data)) if torch_input else data


heatmap_cases = st.tuples(
    st.sampled_from([V - 1, V, V + 1]), st.sampled_from([H - 1, H, H + 1]), st.sampled_from([W - 1, W, W + 1]),
    st.sampled_from([0, 1, 3]), st.booleans(), st.sampled_from(["float32", "float64", "float16", "int32", "bool"]),
    st.sampled_from([None, None, math.nan, math.inf, -math.inf]), st.booleans(), st.booleans(),
    st.integers(0, 2 ** 16))


@pytest.mark.parametrize("backend", ["rust", "torch"])
@bounded(150)
@given(case=heatmap_cases)
def test_any_heatmap_stack_gives_a_bev_or_a_named_error(builders, backend, case):
    views, h, w, joints, last, dtype, poison, torch_input, strided, seed = case
    hm = _heatmaps(views, h, w, joints, last, dtype, poison, torch_input, strided, seed)
    vb = builders[backend]
    shape_ok = views == V and (h, w) == (H, W) and joints > 0
    dtype_ok = dtype in ("float32", "float64", "float16")  # the last two converted (returned in their dtype)
    try:
        bev = vb.bev(hm)
    except ValueError as exc:
        names_argument(exc, "heatmaps")
        assert not (shape_ok and dtype_ok and poison is None), exc
        return
    assert shape_ok and dtype_ok and poison is None
    assert tuple(bev.shape) == (joints, 5, 6) and isinstance(bev, torch.Tensor) == torch_input
    assert bev.dtype == hm.dtype
    values = np.asarray(bev)
    assert np.all(np.isfinite(values)) and values.min() >= 0 and values.max() <= 1


@bounded(120)
@given(cells=st.lists(st.tuples(st.integers(-3, 8), st.integers(-3, 8)), max_size=5),
       as_float=st.booleans(), width=st.sampled_from([2, 2, 2, 1, 3]))
def test_any_cells_give_the_volume_columns_or_a_named_error(builders, cells, as_float, width):
    hm = _heatmaps(V, H, W, J, True, "float32", None, False, False, 1)
    array = np.array(cells, dtype=np.float64 if as_float else np.int64).reshape(len(cells), 2)
    if width != 2:
        array = np.concatenate([array, array], axis=1)[:, :width]
    volume = builders["rust"].volume(hm)
    for backend, vb in builders.items():
        try:
            got = vb.columns(hm, array)
        except ValueError as exc:
            names_argument(exc, "cells")
            inside = all(0 <= x < 5 and 0 <= y < 6 for x, y in cells)
            assert as_float or (cells and (not inside or width != 2)), exc
            continue
        assert not as_float and (not cells or width == 2)  # an empty int array of any width: no cells
        want = np.stack([volume[:, x, y, :] for x, y in cells]) if cells else np.zeros((0, J, 4))
        np.testing.assert_allclose(got, want, atol=1e-5, err_msg=backend)


@bounded(150)
@given(centres=st.lists(st.tuples(st.one_of(st.floats(-2500, 2500), NASTY), st.floats(-2500, 2500),
                                  st.floats(0, 2000)), max_size=3),
       boxes=st.lists(st.tuples(st.one_of(st.floats(0, 2500), NASTY), st.floats(0, 2500)), max_size=3),
       size=st.one_of(st.floats(200, 3000), NASTY), voxels=st.integers(-1, 10), clip=st.booleans())
def test_any_proposals_give_planes_or_a_named_error(builders, centres, boxes, size, voxels, clip):
    hm = _heatmaps(V, H, W, J, False, "float32", None, False, False, 2)
    k = min(len(centres), len(boxes)) if len(centres) != len(boxes) and len(boxes) and len(centres) else None
    centres_a = np.array(centres, dtype=np.float64).reshape(-1, 3)
    boxes_a = np.array(boxes, dtype=np.float64).reshape(-1, 2)
    valid = (len(centres) == len(boxes) and np.all(np.isfinite(centres_a)) and np.all(np.isfinite(boxes_a))
             and np.all(boxes_a >= 0) and math.isfinite(size) and size > 0 and voxels >= 2)
    results = {}
    for backend, vb in builders.items():
        try:
            out = vb.person_planes(hm, centres_a, boxes_a, cube_size_mm=size, cube_voxels=voxels, clip_to_space=clip)
        except ValueError as exc:
            names_argument(exc, "centres", "box_sizes", "cube_size_mm", "cube_voxels", "memory_limit_bytes")
            assert not valid or "memory_limit_bytes" in str(exc), exc
            continue
        assert valid, (k, centres, boxes, size, voxels)
        assert out.planes.shape == (len(centres), 3, J, voxels, voxels)
        planes = np.asarray(out.planes)
        assert np.all(np.isfinite(planes)) and np.all((planes >= 0) & (planes <= 1))
        results[backend] = out.planes
    if len(results) == 2 and np.all(np.abs(centres_a) < 1e7):  # the backends agree (docs: within 1e-5)
        np.testing.assert_allclose(results["rust"], results["torch"], atol=2e-5)


@bounded(200)
@given(size=st.tuples(NASTY, NASTY, NASTY), centre=st.tuples(NASTY, NASTY, NASTY),
       voxels=st.tuples(st.integers(-2, 6), st.integers(-2, 6), st.one_of(st.integers(-2, 6), st.just(2.5))))
def test_any_space_is_built_or_rejected_by_name(size, centre, voxels):
    ok = all(math.isfinite(s) and s > 0 for s in size) and all(map(math.isfinite, centre)) and all(
        isinstance(n, int) and n >= 2 for n in voxels)
    try:
        space = Space(size, centre, voxels)
    except ValueError as exc:
        names_argument(exc, "size_mm", "center_mm", "voxels")
        assert not ok
        return
    assert ok and space.num_voxels == math.prod(voxels)


@bounded(200)
@given(values=st.fixed_dictionaries({"fx": st.one_of(NASTY, st.just("500"), st.none()), "fy": NASTY, "cx": NASTY,
                                     "cy": NASTY}),
       dist=st.one_of(st.just([-0.2, 0.05, 0.0, 0.0, 0.0]), st.lists(st.floats(-0.3, 0.3), min_size=5, max_size=5),
                      st.lists(NASTY, min_size=0, max_size=7)), angle=st.floats(0, 6.3),
       size=st.one_of(st.none(), st.tuples(st.integers(-5, 2000), st.integers(-5, 2000)), st.just((math.nan, 480)),
                       st.just(("wide", 480)), st.just((640,))))
def test_any_camera_is_built_or_rejected_by_name(values, dist, angle, size):
    centre = np.array([4000 * math.cos(angle), 4000 * math.sin(angle), 1500.0])
    R = look_at(centre, np.array([0.0, 0.0, 900.0]))
    try:
        cam = Camera(R, centre, dist=np.array(dist), image_size=size, **values)
    except ValueError as exc:
        names_argument(exc, "fx", "fy", "cx", "cy", "dist", "image_size")
        return
    assert cam.fx > 0 and cam.fy > 0 and len(dist) == 5 and all(map(math.isfinite, dist))
    pixels, valid = cam.project(np.array([[0.0, 0.0, 900.0], [2 * centre[0], 2 * centre[1], 1500.0]]))
    assert not valid[1] and np.isnan(pixels[1]).all()  # behind the camera: invalid, never mirrored
    assert pixels.shape == (2, 2)


SIZES = st.one_of(st.tuples(st.integers(-3, 3000), st.integers(-3, 3000)), st.just((math.nan, 10)),
                  st.just((10,)), st.just(None), st.just(("a", 3)))


@bounded(150)
@given(image=SIZES, heatmap=SIZES, affine=st.lists(NASTY, min_size=6, max_size=6), shape=st.sampled_from([(2, 3), (6,)]))
def test_any_heatmap_geometry_is_built_or_rejected_by_name(image, heatmap, affine, shape):
    try:
        g = HeatmapGeometry(image, heatmap, np.array(affine).reshape(shape))
    except ValueError as exc:
        names_argument(exc, "image_size", "heatmap_size", "image_to_heatmap")
        return
    assert min(g.image_size) >= 1 and min(g.heatmap_size) >= 2 and np.all(np.isfinite(g.image_to_heatmap))


@bounded(100)
@given(points=st.lists(st.tuples(NASTY, NASTY, NASTY), min_size=1, max_size=6))
def test_points_behind_every_camera_are_invalid_in_every_view(points):
    rig = random_rig(np.random.default_rng(3), 4, np.array([0.0, 0.0, 900.0]))
    pts = np.array(points)
    if not np.all(np.isfinite(pts)):
        with pytest.raises(ValueError, match="^points: expected finite"):
            rig.project(pts)
        return
    pixels, valid = rig.project(pts)
    for v, cam in enumerate(rig):
        behind = cam.world_to_camera(pts)[:, 2] <= 0
        assert not valid[v][behind].any() and np.isnan(pixels[v][behind]).all()


def _away_rig(views: int = 4) -> CameraRig:
    cams = []
    for i in range(views):
        angle = i * 2 * math.pi / views
        centre = np.array([3000 * math.cos(angle), 3000 * math.sin(angle), 1500.0])
        R = look_at(centre, 2 * centre * np.array([1, 1, 0]) + np.array([0, 0, 1500.0]))
        cams.append(Camera(R, centre, 500.0, 500.0, 320.0, 240.0, np.array([-0.3, 0.1, 0, 0, 0]), (640, 480),
                           f"away{i}"))
    return CameraRig(tuple(cams))


def _tiny_config(**overrides) -> ModelConfig:  # type: ignore[no-untyped-def]
    base = dict(space=Space((3000.0, 3000.0, 2000.0), (0.0, 0.0, 900.0), (8, 8, 4)),
                heatmap_geometry=HeatmapGeometry.resize((640, 480), (W, H)), num_joints=J, skeleton="toy3",
                root_joints=(0,), cube_voxels=4, max_people=2, min_score=0.0)
    base.update(overrides)
    return ModelConfig(**base)  # type: ignore[arg-type]


def test_a_space_behind_every_camera_gives_zero_evidence_and_no_people():
    rig = _away_rig()
    geometry = HeatmapGeometry.resize((640, 480), (W, H))
    hm = np.ones((4, H, W, J), np.float32)
    for backend in ("rust", "torch"):
        for aggregation in ("mean", "visible"):
            vb = VolumeBuilder(rig, Space((3000, 3000, 2000), (0, 0, 900), (5, 5, 4)), geometry,
                               backend=backend, aggregation=aggregation)  # type: ignore[arg-type]
            assert np.asarray(vb.bev(hm)).max() == 0.0
            planes = vb.person_planes(hm, [[0, 0, 900]], [[2000, 2000]], cube_voxels=6).planes
            assert np.asarray(planes).max() == 0.0
    model = FasterVoxelPose(_tiny_config(min_score=1e-3)).eval()
    with torch.no_grad():
        out = model(hm[None], rig)
    assert not out.valid.any() and torch.isfinite(out.poses).all()


@pytest.fixture(scope="module")
def model_and_rig() -> tuple[FasterVoxelPose, CameraRig]:
    torch.manual_seed(0)
    return FasterVoxelPose(_tiny_config()).eval(), random_rig(np.random.default_rng(5), V, np.array([0.0, 0.0, 900.0]))


@bounded(40)
@given(batch=st.sampled_from([0, 1, 2]), views=st.sampled_from([V - 1, V, V + 1]), joints=st.sampled_from([J - 1, J]),
       last=st.booleans(), dtype=st.sampled_from(["float32", "float64", "int64"]),
       poison=st.sampled_from([None, None, math.nan, math.inf]), rank=st.sampled_from([5, 5, 4]))
def test_the_model_gives_poses_or_a_named_error(model_and_rig, batch, views, joints, last, dtype, poison, rank):
    model, rig = model_and_rig
    shape = (batch, views, H, W, joints) if last else (batch, views, joints, H, W)
    hm = np.random.default_rng(0).uniform(0, 1, shape).astype(dtype)
    if poison is not None and hm.size and dtype != "int64":
        if last:
            hm[:, :, H // 2, W // 2, :] = poison
        else:
            hm[..., H // 2, W // 2] = poison
    if rank == 4:
        hm = hm.reshape(-1, *shape[2:])
    poisoned = poison is not None and dtype != "int64"
    ok = batch > 0 and views == V and joints == J and dtype != "int64" and not poisoned and rank == 5
    try:
        with torch.no_grad():
            out = model(hm, rig)
    except ValueError as exc:
        names_argument(exc, "heatmaps")
        assert not ok, exc
        return
    assert ok
    assert out.poses.shape == (batch, 2, J, 3) and torch.isfinite(out.poses).all()
