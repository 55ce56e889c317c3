"""The online One-Euro filter: against a plain per-joint reference, gaps, ids, and in Pipeline."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from fastervoxelpose import FasterVoxelPose, Pipeline, TrackerConfig
from fastervoxelpose.io.results import Person
from fastervoxelpose.io.sources import FrameInput
from fastervoxelpose.tracking.smoothing import OneEuroConfig, OneEuroFilter, OnlineSmoother

from test_models_support import batch, panoptic_rig, small_config


def one_euro_reference(points: np.ndarray, fps: float, cfg: OneEuroConfig) -> np.ndarray:
    """Casiez et al.'s filter written out for one joint ``(T, 3)``: the speed from the previous
    filtered value, its own low-pass, the cut-off from the speed's norm."""
    def alpha(cutoff: float, dt: float) -> float:
        return 1.0 / (1.0 + 1.0 / (2 * math.pi * cutoff) / dt)

    out = np.zeros_like(points)
    x_hat, dx_hat = points[0], np.zeros(3)
    out[0] = x_hat
    dt = 1.0 / fps
    for t in range(1, len(points)):
        dx = (points[t] - x_hat) / dt
        a_d = alpha(cfg.derivative_cutoff_hz, dt)
        dx_hat = a_d * dx + (1 - a_d) * dx_hat
        a = alpha(cfg.min_cutoff_hz + cfg.beta * float(np.linalg.norm(dx_hat)), dt)
        x_hat = a * points[t] + (1 - a) * x_hat
        out[t] = x_hat
    return out


def test_one_euro_matches_the_reference_and_lowers_jitter():
    rng = np.random.default_rng(0)
    T, J = 120, 4
    motion = np.cumsum(rng.normal(scale=4.0, size=(T, J, 3)), axis=0)
    noisy = motion + rng.normal(scale=10.0, size=(T, J, 3))
    cfg = OneEuroConfig()
    f = OneEuroFilter(30.0, cfg)
    out = np.stack([f(100 + t, noisy[t]) for t in range(T)])
    for j in range(J):
        np.testing.assert_allclose(out[:, j], one_euro_reference(noisy[:, j], 30.0, cfg), atol=1e-9)
    acc = lambda x: np.linalg.norm(x[2:] - 2 * x[1:-1] + x[:-2], axis=-1).mean()  # noqa: E731
    assert acc(out) < 0.3 * acc(noisy)
    with pytest.raises(ValueError, match="increasing"):
        f(100, noisy[0])


def test_one_euro_gaps_keep_the_state_then_restart():
    cfg = OneEuroConfig(max_gap=3)
    f = OneEuroFilter(10.0, cfg)
    p = np.zeros((2, 3))
    f(0, p)
    moved = p + 100.0
    missing = moved.copy()
    missing[1] = np.nan
    out = f(1, missing)
    assert np.isnan(out[1]).all() and 0 < out[0, 0] < 100  # joint 0 filtered, joint 1 missing
    out = f(3, moved)  # joint 1: a 2-frame gap, bridged: filtered from its old state with dt = 0.3 s
    assert 0 < out[1, 0] < 100
    out = f(10, moved + 50)  # a 7-frame gap > max_gap: restarts at the measurement
    np.testing.assert_array_equal(out, moved + 50)


def test_online_smoother_keeps_one_filter_per_track_and_passes_tentative_people():
    s = OnlineSmoother(30.0)
    rng = np.random.default_rng(1)
    a = [rng.normal(size=(17, 3)) * 100 for _ in range(3)]
    b = [rng.normal(size=(17, 3)) * 100 + 2000 for _ in range(3)]
    fa, fb = OneEuroFilter(30.0), OneEuroFilter(30.0)
    for t in range(3):
        people = [Person(4, 0.9, "coco17", a[t]), Person(None, 0.5, "coco17", b[t]), Person(7, 0.8, "coco17", b[t])]
        out = s.smooth(t, people)
        np.testing.assert_allclose(out[0].joints, fa(t, a[t]))
        np.testing.assert_array_equal(out[1].joints, b[t])
        np.testing.assert_allclose(out[2].joints, fb(t, b[t]))
        assert people[0].joints is a[t]  # inputs untouched
    s.smooth(20, [])  # both tracks unseen for longer than max_gap: forgotten
    out = s.smooth(21, [Person(4, 0.9, "coco17", a[0])])
    np.testing.assert_array_equal(out[0].joints, a[0])


def test_pipeline_smoother_smooths_the_tracked_people():
    torch.manual_seed(0)
    model = FasterVoxelPose(small_config(min_score=-1.0)).eval()
    rig = panoptic_rig()
    hm, _, _ = batch(rig, model.config, [2, 2, 2, 2], seed=3)
    frames = [FrameInput(10 + i, hm[i]) for i in range(len(hm))]
    ids_at_once = TrackerConfig(min_hits=1)
    # a random network: its raw slots (refine='none') give the tracker people to smooth
    with Pipeline(model, rig, overlap=False, tracker_config=ids_at_once, refine="none") as plain:
        raw = list(plain.run(frames))
    with Pipeline(model, rig, overlap=False, tracker_config=ids_at_once, smoother=OnlineSmoother(30.0),
                  refine="none") as smooth:
        smoothed = list(smooth.run(frames))
    reference = OnlineSmoother(30.0)
    for r, s in zip(raw, smoothed):
        expected = reference.smooth(r.frame, r.people)
        assert [p.id for p in s.people] == [p.id for p in expected]
        for p, q in zip(s.people, expected):
            np.testing.assert_allclose(p.joints, q.joints)
    assert any(p.id is not None for r in raw for p in r.people)
    assert any(not np.allclose(p.joints, q.joints) for r, s in zip(raw, smoothed) for p, q in zip(r.people, s.people)
               if p.id is not None)
