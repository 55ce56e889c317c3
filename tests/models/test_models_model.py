"""The end-to-end model: shapes, training mode, gradients, backend parity, bf16, errors, overfit."""

import dataclasses

import numpy as np
import pytest
import torch

from fastervoxelpose import Space
from fastervoxelpose.core.config import ModelConfig
from fastervoxelpose.models import FasterVoxelPose, LossConfig, PoseTargets
from fastervoxelpose.models.losses import match_proposals, substitute_boxes

from conftest import Recovering
from test_models_support import batch, panoptic_rig, small_config


@pytest.fixture(scope="module")
def rig():
    return panoptic_rig()


def spread_init(model, seed=0):
    """PyTorch's default init instead of the reference's N(0, 0.001): distinct, well-separated
    outputs, so that tiny volume differences cannot reorder near-tied peaks."""
    torch.manual_seed(seed)
    for m in model.modules():
        if hasattr(m, "reset_parameters") and not isinstance(m, torch.nn.BatchNorm2d | torch.nn.BatchNorm1d):
            m.reset_parameters()
    return model


@pytest.mark.parametrize("min_score, expected_valid", [(float("inf"), 0), (None, 1), (float("-inf"), 4)])
def test_inference_shapes_with_0_1_and_k_people(rig, min_score, expected_valid):
    cfg = small_config(min_score=0.0 if min_score is None else min_score)
    model = spread_init(FasterVoxelPose(cfg)).eval()
    hm, _, _ = batch(rig, cfg, [2, 1])
    if min_score is None:  # between the best and the second-best score of frame 0
        with torch.no_grad():
            s = model(hm, rig).scores[0].sort(descending=True).values
        min_score = float((s[0] + s[1]) / 2)
        model.config = dataclasses.replace(cfg, min_score=min_score)
    with torch.no_grad():
        out = model(hm, rig)
    b, k, j = 2, cfg.max_people, cfg.num_joints
    assert out.poses.shape == (b, k, j, 3) and out.scores.shape == (b, k) and out.valid.shape == (b, k)
    assert out.roots.shape == (b, k, 3) and out.boxes.shape == (b, k, 2)
    assert out.plane_poses.shape == (b, k, 3, j, 2) and out.plane_weights.shape == (b, k, 3, j)
    assert out.bev_heatmap.shape == (b, *cfg.space.voxels[:2]) and out.height_heatmaps.shape == (b, k, 8)
    assert int(out.valid[0].sum()) == expected_valid
    assert bool((out.poses[~out.valid] == 0).all())
    if expected_valid:
        pose = out.poses[0][out.valid[0]]
        # every joint lies in its person cube around the root
        assert bool(((pose - out.roots[0][out.valid[0]][:, None]).abs() <= cfg.cube_size_mm / 2 + 1e-3).all())


def test_the_joint_network_runs_on_the_gated_proposals_only(rig):
    """``proposal_gates`` (the refinement's proposal gate): the gated-out proposals leave
    ``valid`` and get no joints; the kept ones' joints are the ungated run's."""
    cfg = small_config(min_score=float("-inf"))
    model = spread_init(FasterVoxelPose(cfg)).eval()
    heatmaps, poses, counts = batch(rig, cfg, [2, 1])
    with torch.no_grad():
        plain = model(heatmaps, rig)
    valid = plain.valid.numpy()
    assert valid.sum() >= 2, "the fixture needs two valid proposals"
    drop = int(np.flatnonzero(valid[0])[0])
    seen: list[np.ndarray] = []

    def gate(roots: np.ndarray) -> np.ndarray:
        seen.append(roots)
        keep = np.ones(len(roots), bool)
        keep[0] = False
        return keep
    with torch.no_grad():
        gated = model(heatmaps, rig, proposal_gates=[gate] + [None] * (len(valid) - 1))
    np.testing.assert_allclose(seen[0], plain.roots.numpy()[0][valid[0]], atol=1e-4)
    expected = valid.copy()
    expected[0, drop] = False
    np.testing.assert_array_equal(gated.valid.numpy(), expected)
    assert (gated.poses.numpy()[0, drop] == 0).all()
    np.testing.assert_allclose(gated.poses.numpy()[expected], plain.poses.numpy()[expected], atol=1e-3)
    with pytest.raises(ValueError, match="proposal_gates: expected one per frame"):
        model(heatmaps, rig, proposal_gates=[])
    with pytest.raises(ValueError, match=r"proposal_gates\[0\]: expected"):
        model(heatmaps, rig, proposal_gates=[lambda r: np.ones(1, int)] * len(valid))


def test_a_recovering_gate_gives_the_joint_network_its_roots(rig):
    """A :class:`RecoveringGate`'s root, with every slot taken: one slot is added to each frame;
    the recovered slot is valid, holds that root, the bird's-eye heatmap's value at its cell as
    its score and a pose inside its cube; the other slots are the plain run's."""
    cfg = small_config(min_score=float("-inf"))
    model = spread_init(FasterVoxelPose(cfg)).eval()
    heatmaps, poses, _ = batch(rig, cfg, [2, 1])
    with torch.no_grad():
        plain = model(heatmaps, rig)
    k = cfg.max_people
    assert plain.valid[0].all(), "the fixture needs every slot of frame 0 taken"
    extra = np.array([[400.0, -300.0, 900.0]])
    gate = Recovering(extra)
    with torch.no_grad():
        out = model(heatmaps, rig, proposal_gates=[gate, None])
    np.testing.assert_allclose(gate.seen, plain.roots.numpy()[0][plain.valid.numpy()[0]], atol=1e-4)
    assert out.valid.shape == (2, k + 1) and out.poses.shape[1] == out.height_heatmaps.shape[1] == k + 1
    assert out.recovered.numpy().tolist() == [[False] * k + [True], [False] * (k + 1)]
    assert not out.valid[1, k] and out.scores[1, k] == -torch.inf
    np.testing.assert_allclose(out.roots[0, k].numpy(), extra[0], atol=1e-3)
    cell = np.round((extra[0, :2] - cfg.space.origin_mm[:2]) / cfg.space.spacing_mm[:2]).astype(int)
    assert float(out.scores[0, k]) == pytest.approx(float(out.bev_heatmap[0, cell[0], cell[1]]), abs=1e-6)
    assert bool(((out.poses[0, k] - out.roots[0, k]).abs() <= cfg.cube_size_mm / 2 + 1e-3).all())
    assert float(out.poses[0, k].abs().sum()) > 0
    np.testing.assert_allclose(out.poses[:, :k].numpy()[plain.valid.numpy()], plain.poses.numpy()[plain.valid.numpy()],
                               atol=1e-3)
    with torch.no_grad():
        assert not model(heatmaps, rig).recovered.any(), "no gate, nothing recovered"


@pytest.mark.parametrize("people", [[0], [1], [3, 0]])
def test_training_shapes_and_losses_with_0_1_and_k_people(rig, people):
    cfg = small_config()
    model = FasterVoxelPose(cfg).train()
    hm, poses, n = batch(rig, cfg, people)
    out = model(hm, rig, PoseTargets(poses, n), loss_config=LossConfig(train_proposals="ground_truth"))
    assert set(out.losses) == {"heatmap_2d", "box", "offset", "heatmap_1d", "plane", "fused"}
    assert out.matched.shape == (len(people), cfg.max_people)
    assert bool(torch.isfinite(out.loss))
    out.loss.backward()
    if sum(people) == 0:
        assert float(out.losses["fused"].detach()) == 0.0 and float(out.losses["box"].detach()) == 0.0


@pytest.mark.parametrize("mode", ["ground_truth", "matched"])
def test_every_trainable_parameter_gets_a_gradient(rig, mode):
    cfg, losses = small_config(max_people=24), LossConfig(train_proposals=mode, match_radius_mm=5000.0)
    model = FasterVoxelPose(cfg).train()
    hm, poses, n = batch(rig, cfg, [2, 1])
    out = model(hm, rig, PoseTargets(poses, n), loss_config=losses)
    assert mode == "ground_truth" or bool(out.valid.any())
    if mode == "matched":  # ground-truth box substitution: never narrower than truth - 0.1 x cube
        gt_roots = poses[:, :, list(cfg.root_joints)].mean(-2)
        truth = (2 * (poses[..., :2] - gt_roots[:, :, None, :2]).abs().amax(-2) + cfg.box_margin_mm)
        matched_truth = torch.gather(truth, 1, out.matched.clamp(min=0)[..., None].expand(-1, -1, 2))
        slack = losses.box_tolerance * cfg.cube_size_mm
        assert bool((out.boxes[out.valid] >= matched_truth[out.valid] - slack - 1e-3).all())
    out.loss.backward()
    missing = [name for name, p in model.named_parameters()
               if p.requires_grad and (p.grad is None or float(p.grad.abs().sum()) == 0)]
    assert missing == []


def test_matching_within_the_radius():
    centres = torch.tensor([[[0.0, 0, 0], [1000, 0, 0], [0, 450, 0], [3000, 0, 0]]])
    roots = torch.tensor([[[0.0, 400, 0], [1000, 100, 0], [3000, 0, 0]]])
    mask = torch.tensor([[True, True, False]])
    candidate = torch.tensor([[True, True, True, True]])
    assert match_proposals(centres, candidate, roots, mask, 500.0).tolist() == [[0, 1, 0, -1]]
    candidate[0, 1] = False
    assert match_proposals(centres, candidate, roots, mask, 500.0).tolist() == [[0, -1, 0, -1]]


def test_box_substitution_replaces_both_widths():
    pred = torch.tensor([[0.5, 0.5], [0.3, 0.6], [0.45, 0.45]])
    truth = torch.tensor([[0.5, 0.5], [0.5, 0.5], [0.5, 0.5]])
    assert torch.equal(substitute_boxes(pred, truth, 0.1), torch.tensor([[0.5, 0.5], [0.5, 0.5], [0.45, 0.45]]))


def test_rust_and_torch_backends_agree(rig):
    cfg = small_config(min_score=float("-inf"))
    hm, _, _ = batch(rig, cfg, [2, 3])
    outs = []
    for backend in ("rust", "torch"):
        model = spread_init(FasterVoxelPose(dataclasses.replace(cfg, volume_backend=backend))).eval()
        with torch.no_grad():
            outs.append(model(hm, rig))
    rust, ref = outs
    assert torch.equal(rust.valid, ref.valid)
    assert float((rust.roots - ref.roots).abs().max()) <= 1e-3
    assert float((rust.poses - ref.poses).abs().max()) <= 1e-3
    assert torch.allclose(rust.scores, ref.scores, rtol=1e-4, atol=1e-6)


def test_channel_last_and_numpy_inputs_give_the_same_answer(rig):
    cfg = small_config(min_score=float("-inf"))
    model = spread_init(FasterVoxelPose(cfg)).eval()
    hm, _, _ = batch(rig, cfg, [2])
    with torch.no_grad():
        a = model(hm, rig)
        b = model(hm.permute(0, 1, 3, 4, 2).contiguous(), rig)
        c = model(hm.numpy(), rig)
    assert torch.equal(a.poses, b.poses) and torch.equal(a.poses, c.poses)


def test_bf16_channels_last_inference_runs_close_to_fp32(rig):
    cfg = small_config(min_score=float("-inf"))
    model = spread_init(FasterVoxelPose(cfg)).eval()
    hm, _, _ = batch(rig, cfg, [2])
    with torch.no_grad():
        fp32 = model(hm, rig)
        bf16 = model.optimize_for_inference(bf16=True)(hm, rig)
    assert bf16.poses.dtype == torch.float32
    same = fp32.valid & bf16.valid & (fp32.roots - bf16.roots).norm(dim=-1).lt(1.0)
    assert bool(same.any())
    # bf16 keeps ~3 significant digits in the CNNs: poses within a few cm of fp32
    assert float((fp32.poses[same] - bf16.poses[same]).abs().max()) < 100.0


def test_bad_inputs_raise_value_errors_naming_the_argument(rig):
    cfg = small_config()
    model = FasterVoxelPose(cfg).eval()
    hm, poses, n = batch(rig, cfg, [1])
    with pytest.raises(ValueError, match=r"heatmaps: expected 5 views"):
        model(hm[:, :4], rig)
    with pytest.raises(ValueError, match="heatmaps: expected 5 dimensions"):
        model(hm[0], rig)
    with pytest.raises(ValueError, match="heatmaps: expected"):
        model(hm[..., :30], rig)
    with pytest.raises(ValueError, match="rig: expected a CameraRig"):
        model(hm, list(rig))
    with pytest.raises(ValueError, match="targets.poses"):
        model(hm, rig, PoseTargets(poses[..., :2], n))
    with pytest.raises(ValueError, match="targets.num_people"):
        model(hm, rig, PoseTargets(poses, torch.tensor([5])))
    with pytest.raises(ValueError, match="space: expected voxels divisible by 4"):
        small_config(space=dataclasses.replace(cfg.space, voxels=(30, 24, 8)))
    with pytest.raises(ValueError, match="config"):
        FasterVoxelPose({"space": cfg.space})


def test_overfits_one_fixed_batch(rig):
    """The loss on one fixed batch falls by more than 90% within 100 Adam steps (typically ~60)."""
    torch.manual_seed(0)
    cfg = small_config(cube_voxels=8,
                       space=Space((4000.0, 3000.0, 2000.0), (0.0, -500.0, 800.0), (16, 12, 4)))
    model = FasterVoxelPose(cfg).train()
    hm, poses, n = batch(rig, cfg, [2, 1], seed=3)
    targets = PoseTargets(poses, n)
    optimiser = torch.optim.Adam(model.parameters(), lr=5e-4)
    losses = []
    for _ in range(100):
        optimiser.zero_grad()
        loss = model(hm, rig, targets, loss_config=LossConfig(train_proposals="ground_truth")).loss
        loss.backward()
        optimiser.step()
        losses.append(float(loss.detach()))
        if losses[-1] < 0.1 * losses[0]:
            break
    assert min(losses) < 0.1 * losses[0], losses[::10]


def test_presets_carry_the_reference_numbers():
    p = ModelConfig.panoptic()
    assert p.space.voxels == (80, 80, 20) and p.max_people == 10 and p.min_score == 0.3 and p.num_joints == 15
    s = ModelConfig.shelf()
    assert s.num_joints == 17 and s.root_joints == (11, 12) and s.min_score == 0.1
    assert ModelConfig.from_dict(p.to_dict()) == p


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_torch_core_gives_the_cpu_rust_answer(rig):
    cfg = small_config(min_score=float("-inf"))
    hm, _, _ = batch(rig, cfg, [2, 3])
    cpu = spread_init(FasterVoxelPose(cfg)).eval()
    gpu = FasterVoxelPose(cfg)
    gpu.load_state_dict(cpu.state_dict())
    gpu = gpu.cuda().eval()
    with torch.no_grad():
        a, b = cpu(hm, rig), gpu(hm.cuda(), rig)
    assert b.poses.device.type == "cuda"
    assert torch.equal(a.valid, b.valid.cpu())
    assert float((a.roots - b.roots.cpu()).abs().max()) <= 1e-2
    assert float((a.poses - b.poses.cpu()).abs().max()) <= 1e-2
