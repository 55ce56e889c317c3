"""The pictures: bird's-eye map with boxes, planes, 3D skeletons, reprojections; each drawn from
known inputs and checked to put ink where the people are."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from fastervoxelpose import Space  # noqa: E402
from fastervoxelpose.rigs.formats import load_rig
from fastervoxelpose.training.data import standing_coco17  # noqa: E402
from fastervoxelpose.video.pictures import plot_bev, plot_planes, plot_skeletons_3d, plot_views  # noqa: E402


def rgb(fig) -> np.ndarray:
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3]


def test_bev_boxes_and_views(tmp_path):
    import matplotlib.pyplot as plt

    space = Space((8000.0, 8000.0, 2000.0), (0.0, 0.0, 800.0), (80, 80, 20))
    bev = np.zeros((80, 80))
    bev[60, 20] = 1.0  # x index 60 -> +2000 mm, y index 20 -> -2000 mm
    fig, ax = plt.subplots()
    plot_bev(bev, space, np.array([[2000.0, -2000.0, 900.0]]), np.array([[800.0, 800.0]]), np.array([0.9]), ax=ax)
    xlim, ylim = ax.get_xlim(), ax.get_ylim()
    assert xlim[0] <= -4000 and xlim[1] >= 4000 and ylim[0] <= -4000
    assert len(ax.patches) == 1 and ax.texts[0].get_text() == "0.90"
    fig.savefig(tmp_path / "bev.png")
    plt.close(fig)

    rig = load_rig("builtin:shelf")
    person = standing_coco17()[0] + [450.0, -320.0, 0.0]
    fig = plot_views(rig, person[None], "coco17")
    axes = fig.axes
    assert len(axes) == 6 and not axes[5].axison  # 5 views in 3 columns, the 6th hidden
    px, ok = rig[0].project(person)
    line = axes[0].lines[-1]  # the joints
    np.testing.assert_allclose(line.get_xdata(), px[ok, 0])
    fig.savefig(tmp_path / "views.png")
    plt.close(fig)


def test_planes_and_3d(tmp_path):
    import matplotlib.pyplot as plt

    planes = np.zeros((1, 3, 17, 16, 16))
    planes[0, :, :, 8, 8] = 1.0
    person = standing_coco17()[0]
    fig = plot_planes(planes, np.array([[-1000.0, -1000.0, -200.0]]), 2000.0 / 15, None, person[None], "coco17")
    assert len(fig.axes) == 3
    fig.savefig(tmp_path / "planes.png")
    plt.close(fig)
    rig = load_rig("builtin:shelf")
    fig = plt.figure()
    ax = fig.add_subplot(projection="3d")
    plot_skeletons_3d(person[None], "coco17", Space((8000.0, 8000.0, 2000.0), (450.0, -320.0, 800.0), (8, 8, 4)),
                      rig, ax=ax)
    img = rgb(fig)
    assert (img < 128).any()  # something drawn
    fig.savefig(tmp_path / "3d.png")
    plt.close(fig)
