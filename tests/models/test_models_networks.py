"""The building blocks and networks: parameter counts, shapes, initialisation, soft-argmax, fusion."""

import pytest
import torch
from torch import nn

from fastervoxelpose.models import BirdsEyeNet, HeightNet, PlaneNet, WeightNet, fuse_planes, soft_argmax_2d
from fastervoxelpose.models.blocks import EncoderDecoder



def count(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


@pytest.mark.parametrize("joints, expected", [
    (15, (1_132_931, 386_465, 1_114_831, 2_561)),
    (17, (1_134_499, 386_689, 1_116_465, 2_561)),
])
def test_parameter_counts_match_the_reference(joints, expected):
    got = (count(BirdsEyeNet(joints, offset_head=False)), count(HeightNet(joints)), count(PlaneNet(joints)),
           count(WeightNet()))
    assert got == expected


def test_offset_head_is_one_more_branch_and_on_by_default():
    with_offset, without = BirdsEyeNet(15), BirdsEyeNet(15, offset_head=False)
    branch = 32 * 32 * 9 + 32 + 32 * 2 + 2
    assert count(with_offset) - count(without) == branch


def test_shapes_of_each_network():
    out = BirdsEyeNet(3)(torch.rand(2, 3, 16, 12))
    assert out.heatmap.shape == (2, 16, 12) and out.size.shape == (2, 2, 16, 12) and out.offset.shape == (2, 2, 16, 12)
    assert BirdsEyeNet(3, offset_head=False)(torch.rand(1, 3, 8, 8)).offset is None
    assert HeightNet(3)(torch.rand(5, 3, 20)).shape == (5, 20)
    assert PlaneNet(3)(torch.rand(4, 3, 16, 16)).shape == (4, 3, 16, 16)
    weights = WeightNet()(torch.randn(4, 3, 16, 16))
    assert weights.shape == (4, 3) and bool(((weights > 0) & (weights < 1)).all())


def test_encoder_decoder_needs_sizes_divisible_by_four():
    EncoderDecoder(2)(torch.rand(1, 32, 8, 12))
    with pytest.raises(RuntimeError):
        EncoderDecoder(2)(torch.rand(1, 32, 10, 12))


def test_reference_initialisation():
    net = PlaneNet(15)
    convs = [m for m in net.modules() if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d))]
    weights = torch.cat([m.weight.detach().flatten() for m in convs])
    assert abs(float(weights.std()) - 0.001) < 1e-4
    assert all(float(m.bias.detach().abs().max()) == 0 for m in convs)
    bns = [m for m in net.modules() if isinstance(m, nn.BatchNorm2d)]
    assert all(bool((m.weight == 1).all()) and bool((m.bias == 0).all()) for m in bns)


def test_soft_argmax_of_a_one_hot_map_returns_its_index():
    maps = torch.zeros(2, 3, 16, 12)
    cells = [(0, 0), (5, 7), (15, 11), (3, 0), (9, 4), (12, 2)]
    for n, (r, c) in enumerate(cells):
        maps.view(-1, 16, 12)[n, r, c] = 1.0
    coords, peak = soft_argmax_2d(maps, beta=100.0)
    assert torch.allclose(coords.reshape(-1, 2), torch.tensor(cells, dtype=torch.float32), atol=1e-4)
    assert bool((peak > 0.9999).all())


def test_soft_argmax_is_fractional_between_two_equal_peaks():
    maps = torch.zeros(1, 8, 8)
    maps[0, 2, 3] = maps[0, 2, 4] = 1.0
    coords, _ = soft_argmax_2d(maps)
    assert torch.allclose(coords, torch.tensor([[2.0, 3.5]]), atol=1e-4)


def test_equal_fusion_weights_give_the_mean():
    planes = torch.randn(4, 3, 5, 2) * 1000
    fused = fuse_planes(planes, torch.full((4, 3, 5), 0.37))
    x = (planes[:, 0, :, 0] + planes[:, 1, :, 0]) / 2
    y = (planes[:, 0, :, 1] + planes[:, 2, :, 0]) / 2
    z = (planes[:, 1, :, 1] + planes[:, 2, :, 1]) / 2
    assert torch.allclose(fused, torch.stack([x, y, z], dim=-1), atol=1e-3)


def test_fusion_follows_the_weights():
    planes = torch.zeros(1, 3, 1, 2)
    planes[0, 0, 0] = torch.tensor([10.0, 20.0])   # xy
    planes[0, 1, 0] = torch.tensor([30.0, 40.0])   # xz
    planes[0, 2, 0] = torch.tensor([50.0, 60.0])   # yz
    weights = torch.tensor([[[3.0], [1.0], [1.0]]])
    fused = fuse_planes(planes, weights)[0, 0]
    assert torch.allclose(fused, torch.tensor([(3 * 10 + 30) / 4, (3 * 20 + 50) / 4, (40 + 60) / 2]))
    with pytest.raises(ValueError, match="plane_coords"):
        fuse_planes(torch.zeros(1, 2, 1, 2), torch.zeros(1, 2, 1))


def test_weight_net_eval_fast_path_equals_the_layer_by_layer_path():
    torch.manual_seed(0)
    net = WeightNet()
    net.train()
    net(torch.randn(4, 6, 16, 16) * 3)  # running statistics away from the defaults
    with torch.no_grad():
        bn = net.features[1]
        bn.weight.uniform_(-1, 1)  # negative scales too: the fold happens before the max
        bn.bias.uniform_(-1, 1)
    net.eval()
    maps = torch.randn(3, 5, 16, 16)
    with torch.no_grad():
        reference = net.score(net.features(maps.reshape(15, 1, 16, 16))).reshape(3, 5)
        assert torch.allclose(net(maps), reference, atol=1e-6)
        many = torch.randn(5, 15, 8, 8)  # 75 maps: four chunks of the eval path
        net.EVAL_CHUNK_BYTES = 20 * (4 * 32 * 4 * 4 * 4)  # 20 maps of 8 x 8 per chunk
        assert torch.allclose(net(many), net.score(net.features(many.reshape(75, 1, 8, 8))).reshape(5, 15), atol=1e-6)
        odd = torch.randn(2, 2, 15, 15)  # odd sizes take the layer-by-layer path
        assert torch.allclose(net(odd), net.score(net.features(odd.reshape(4, 1, 15, 15))).reshape(2, 2))
