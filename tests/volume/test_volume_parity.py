"""Every kernel of both backends against the brute-force numpy reference (and each other), on
random rigs and on the real Shelf, Campus and Panoptic rigs, plus the official implementation's
own outputs on the real Panoptic rig."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fastervoxelpose import HeatmapGeometry, Space, VolumeBuilder
from fastervoxelpose.rigs.formats import load_panoptic, load_voxelpose_json

import reference
from conftest import PANOPTIC_HD5, data_path, random_rig

TOLERANCE = 1e-5


def blob_heatmaps(rng, views, height, width, joints, blobs=6):
    """Smooth heatmaps with a few Gaussian blobs per joint plus low noise (float32, channel-last)."""
    y, x = np.mgrid[0:height, 0:width]
    hm = rng.uniform(0, 0.05, (views, height, width, joints))
    for v in range(views):
        for j in range(joints):
            for _ in range(blobs):
                cx, cy, s = rng.uniform(0, width), rng.uniform(0, height), rng.uniform(1.5, 4)
                hm[v, :, :, j] += np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * s * s))
    return hm.astype(np.float32)


def check_all_kernels(rig, views, space, heatmaps, aggregation, centres, boxes, cube_size, cube_voxels):
    rust = VolumeBuilder(rig, space, views, aggregation=aggregation, backend="rust")
    torch_backend = VolumeBuilder(rig, space, views, aggregation=aggregation, backend="torch")
    expected = reference.volume(rig, views, space, heatmaps, aggregation)
    assert expected.max() > 0.05, "the test scene should hold evidence"
    for builder in (rust, torch_backend):
        vol = builder.volume(heatmaps)
        assert vol.shape == expected.shape and vol.dtype == np.float32
        assert np.abs(vol - expected).max() <= TOLERANCE
        assert np.abs(builder.bev(heatmaps) - expected.max(-1)).max() <= TOLERANCE
        cells = np.array([[0, 0], [space.voxels[0] - 1, space.voxels[1] - 1], [space.voxels[0] // 2, 1]])
        cols = builder.columns(heatmaps, cells)
        assert np.abs(cols - expected[:, cells[:, 0], cells[:, 1]].transpose(1, 0, 2)).max() <= TOLERANCE
    for clip in (False, True):
        ref_planes = reference.person_planes(rig, views, heatmaps, centres, boxes, cube_size, cube_voxels, aggregation,
                                             space.bounds_mm if clip else None)
        for builder in (rust, torch_backend):
            result = builder.person_planes(heatmaps, centres, boxes, cube_size_mm=cube_size, cube_voxels=cube_voxels,
                                           clip_to_space=clip)
            assert result.planes.shape == ref_planes.shape
            assert np.abs(result.planes - ref_planes).max() <= TOLERANCE
            assert np.allclose(result.origins, centres - cube_size / 2)
            assert result.spacing_mm == pytest.approx(cube_size / (cube_voxels - 1))


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("aggregation", ["mean", "visible"])
def test_random_rigs(seed, aggregation):
    rng = np.random.default_rng(seed)
    num_cameras = int(rng.integers(3, 13))
    image_size = (int(rng.integers(300, 1300)), int(rng.integers(200, 900)))
    target = np.array([rng.uniform(-1000, 1000), rng.uniform(-1000, 1000), 900.0])
    rig = random_rig(rng, num_cameras, target, image_size=image_size, distortion=seed % 3 != 0)
    heatmap_size = (int(rng.integers(16, 90)), int(rng.integers(12, 70)))
    if seed % 2:
        views = [HeatmapGeometry.letterbox(image_size, (heatmap_size[0] * 4, heatmap_size[1] * 4), heatmap_size)] * num_cameras
    else:
        views = [HeatmapGeometry.resize(image_size, heatmap_size)] * num_cameras
    space = Space(tuple(rng.uniform([3000, 2500, 1500], [7000, 6000, 2500])), tuple(target + [0, 0, -100]),
                  tuple(int(v) for v in rng.integers([9, 7, 4], [26, 21, 12])))
    joints = int(rng.choice([1, 5, 14, 15, 17, 20]))
    heatmaps = blob_heatmaps(rng, num_cameras, heatmap_size[1], heatmap_size[0], joints)
    people = int(rng.integers(1, 4))
    centres = target + rng.uniform([-800, -800, -200], [800, 800, 200], (people, 3))
    boxes = rng.uniform(300, 2200, (people, 2))
    check_all_kernels(rig, views, space, heatmaps, aggregation, centres, boxes, 2000.0, int(rng.integers(6, 18)))


REAL_RIGS = {
    # name: (loader, image size, network input size, heatmap size, space size, space centre)
    "shelf": (lambda: load_voxelpose_json(data_path("shelf", "calibration_shelf.json"), (1032, 776)),
              (1032, 776), (800, 608), (200, 152), (8000, 8000, 2000), (450, -320, 800)),
    "campus": (lambda: load_voxelpose_json(data_path("campus", "calibration_campus.json"), (360, 288)),
               (360, 288), (800, 640), (200, 160), (12000, 12000, 2000), (3000, 4500, 1000)),
    "panoptic": (lambda: load_panoptic(data_path("panoptic", "160906_band1", "calibration_160906_band1.json"),
                                       PANOPTIC_HD5),
                 (1920, 1080), (960, 512), (240, 128), (8000, 8000, 2000), (0, -500, 800)),
}


@pytest.mark.parametrize("name", sorted(REAL_RIGS))
@pytest.mark.parametrize("aggregation", ["mean", "visible"])
def test_real_rigs(name, aggregation):
    load, image_size, input_size, heatmap_size, size, centre = REAL_RIGS[name]
    rig = load()
    rng = np.random.default_rng(7)
    views = [HeatmapGeometry.letterbox(image_size, input_size, heatmap_size)] * len(rig)
    space = Space(size, centre, (27, 22, 9))
    heatmaps = blob_heatmaps(rng, len(rig), heatmap_size[1], heatmap_size[0], 17 if name != "panoptic" else 15, 10)
    centres = np.array(centre, dtype=float) + rng.uniform([-1500, -1500, -200], [1500, 1500, 200], (3, 3))
    check_all_kernels(rig, views, space, heatmaps, aggregation, centres, rng.uniform(500, 1500, (3, 2)), 2000.0, 14)


def test_matches_the_official_implementation_on_the_real_panoptic_rig():
    official = np.load(data_path("reference_vectors", "official_fvp_panoptic_demo.npz"))
    rig = load_voxelpose_json(data_path("panoptic", "fvp_demo_160906", "calibration.json"), image_size=(1920, 1080))
    geometry = HeatmapGeometry.letterbox((1920, 1080), (960, 512), (240, 128))
    assert np.allclose(geometry.image_to_heatmap * 4, official["resize_affine"], atol=1e-5)
    space = Space((8000, 8000, 2000), (0, -500, 800), (80, 80, 20))
    builder = VolumeBuilder(rig, space, geometry)
    heatmaps = official["heatmaps"]  # (V, J, H, W): channel-first input
    # The official layer has no behind-camera test and samples past the distortion fold, where
    # far-away points land back inside the image: compare where both projections are defined.
    points = space.voxel_centres().reshape(-1, 3)
    comparable = official["volume_in_front_of_all_cameras"].ravel() & _valid_in_all(rig, points)
    assert comparable.mean() > 0.3  # 31%: the people and the middle of the room
    volume = builder.volume(heatmaps)
    diff = np.abs(volume - official["volume"]).reshape(volume.shape[0], -1)[:, comparable]
    assert diff.max() <= TOLERANCE
    # Person planes: the official cube is snapped to a fine grid; centre ours on the same voxels.
    centres = official["person_cube_offset"].astype(np.float64) + np.array([0.0, -500.0, 800.0])
    result = builder.person_planes(heatmaps, centres, np.full((3, 2), 2000.0), clip_to_space=True)
    for person, origin in enumerate(result.origins):
        # A plane value is comparable where every voxel of the line it reduces is defined.
        axes = [origin[a] + np.arange(64) * result.spacing_mm for a in range(3)]
        cube = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        defined = _valid_in_all(rig, cube).reshape(64, 64, 64)
        masks = [defined.all(2), defined.all(1), defined.all(0)]
        for plane, mask in enumerate(masks):
            assert mask.mean() > 0.4
            diff = np.abs(result.planes[person, plane] - official["person_planes"][person, plane])[:, mask]
            assert diff.max() <= TOLERANCE, (person, plane)


def _valid_in_all(rig, points):
    """Voxels in front of every camera and inside every camera's monotonic distortion range."""
    from fastervoxelpose import Camera
    ok = np.ones(len(points), bool)
    for cam in rig:
        ok &= Camera(cam.R, cam.centre, cam.fx, cam.fy, cam.cx, cam.cy, cam.dist).project(points)[1]
    return ok


def test_channel_first_numpy_and_torch_inputs_give_the_same_answer(rng):
    rig = random_rig(rng, 4, np.array([0.0, 0.0, 900.0]))
    views = HeatmapGeometry.resize((640, 480), (40, 30))
    space = Space((4000, 4000, 2000), (0, 0, 900), (12, 10, 6))
    heatmaps = blob_heatmaps(rng, 4, 30, 40, 7)
    for backend in ("rust", "torch"):
        builder = VolumeBuilder(rig, space, views, backend=backend)
        expected = builder.bev(heatmaps)
        channel_first = np.ascontiguousarray(heatmaps.transpose(0, 3, 1, 2))
        assert np.array_equal(builder.bev(channel_first), expected)
        as_torch = builder.bev(torch.from_numpy(heatmaps))
        assert isinstance(as_torch, torch.Tensor) and np.array_equal(as_torch.numpy(), expected)
        assert np.array_equal(builder.bev(torch.from_numpy(channel_first), layout="channel_first").numpy(), expected)
        planes = builder.person_planes(torch.from_numpy(heatmaps), [[0, 0, 900]], [[800, 800]], cube_voxels=8)
        assert isinstance(planes.planes, torch.Tensor)


def test_a_voxel_behind_a_camera_takes_no_evidence_from_it(rng):
    from fastervoxelpose import Camera, CameraRig
    from conftest import look_at
    K = np.array([[500.0, 0, 160], [0, 500, 120], [0, 0, 1]])
    # Camera 0 looks at the space; camera 1 sits inside it and looks away from the voxels below.
    cams = (Camera.from_rotation_centre(look_at(np.array([0.0, -5000, 1500]), np.zeros(3)), [0, -5000, 1500], K,
                                        image_size=(320, 240), name="front"),
            Camera.from_rotation_centre(look_at(np.array([0.0, 3000, 1000]), np.array([0.0, 9000, 1000])),
                                        [0, 3000, 1000], K, image_size=(320, 240), name="away"))
    rig = CameraRig(cams)
    views = HeatmapGeometry.resize((320, 240), (32, 24))
    space = Space((4000, 4000, 2000), (0, 0, 1000), (9, 9, 5))
    heatmaps = np.zeros((2, 24, 32, 3), np.float32)
    heatmaps[1] = 1.0  # the camera facing away sees evidence everywhere
    for backend in ("rust", "torch"):
        vol = VolumeBuilder(rig, space, views, backend=backend).volume(heatmaps)
        assert np.abs(vol).max() == 0.0  # mirrored projection would have sampled camera 1's heatmap
