"""PoseTracker: birth, death, coasting, crossing, bone-length and shape gating, errors; the CLEAR-MOT
scorer; and the 0-id-switch target at >= 0.5 m on a short synthetic mocap sequence."""

from __future__ import annotations

import numpy as np
import pytest

from fastervoxelpose.core.skeletons import pose_root
from fastervoxelpose.evaluation import tracking as te
from fastervoxelpose.core.skeletons import get_skeleton
from fastervoxelpose.tracking.tracker import PoseTracker, TrackerConfig, model_skeleton

from conftest import DATA

COCO = get_skeleton("coco17")


def person(rng: np.random.Generator, scale: float = 1.0) -> np.ndarray:
    """A standing coco17 person (J, 3) with its mid-hip at the origin (z up, roughly 1.7 m * scale)."""
    x = {"nose": (0, 60, 1600), "l_eye": (30, 50, 1630), "r_eye": (-30, 50, 1630), "l_ear": (70, 0, 1620),
         "r_ear": (-70, 0, 1620), "l_shoulder": (180, 0, 1400), "r_shoulder": (-180, 0, 1400),
         "l_elbow": (220, 0, 1100), "r_elbow": (-220, 0, 1100), "l_wrist": (240, 50, 850),
         "r_wrist": (-240, 50, 850), "l_hip": (100, 0, 950), "r_hip": (-100, 0, 950), "l_knee": (110, 20, 500),
         "r_knee": (-110, 20, 500), "l_ankle": (110, 0, 80), "r_ankle": (-110, 0, 80)}
    pose = np.array([x[j] for j in COCO.joints], dtype=float)
    pose -= [0, 0, 950]
    return pose * scale + rng.normal(0, 2, pose.shape)


def at(pose: np.ndarray, xy, heading: float = 0.0) -> np.ndarray:
    c, s = np.cos(heading), np.sin(heading)
    out = pose.copy()
    out[:, 0], out[:, 1] = c * pose[:, 0] - s * pose[:, 1], s * pose[:, 0] + c * pose[:, 1]
    return out + [xy[0], xy[1], 950]


def test_birth_after_min_hits_and_stable_ids(rng):
    a, b = person(rng), person(rng, 1.1)
    tracker = PoseTracker("coco17", TrackerConfig(min_hits=3))
    history = []
    for t in range(6):
        history.append(tracker.update(np.stack([at(a, (40 * t, 0)), at(b, (2000, 30 * t))]), frame=t))
    assert history[0] == history[1] == [None, None]
    assert history[2] == [0, 1] and all(h == [0, 1] for h in history[2:])
    # detection order does not matter
    assert tracker.update(np.stack([at(b, (2000, 180)), at(a, (240, 0))]), frame=6) == [1, 0]
    assert [t.id for t in tracker.confirmed_tracks] == [0, 1]


def test_death_after_max_misses_and_coasting_through_a_gap(rng):
    a = person(rng)
    tracker = PoseTracker("coco17", TrackerConfig(min_hits=1, max_misses=5))
    for t in range(10):
        assert tracker.update(at(a, (50 * t, 0))[None], frame=t) == [0]
    for t in range(10, 14):  # 4 missed frames: the track coasts at 50 mm/frame
        assert tracker.update(np.zeros((0, 17, 3)), frame=t) == []
    assert tracker.tracks[0].misses == 4
    assert tracker.update(at(a, (50 * 14, 0))[None], frame=14) == [0]
    for t in range(15, 21):  # 6 > max_misses: gone
        tracker.update(np.zeros((0, 17, 3)), frame=t)
    assert tracker.tracks == []
    assert tracker.update(at(a, (50 * 21, 0))[None], frame=21) == [1]  # a new id, never reused


def test_frame_gaps_are_predicted_over_the_gap(rng):
    a = person(rng)
    tracker = PoseTracker("coco17", TrackerConfig(min_hits=1))
    for t in range(8):
        tracker.update(at(a, (60 * t, 0))[None], frame=t)
    assert tracker.update(at(a, (60 * 20, 0))[None], frame=20) == [0]  # 12 frames later, 72 cm further


def test_tentative_tracks_die_on_a_miss_so_false_positives_take_no_ids(rng):
    a = person(rng)
    tracker = PoseTracker("coco17", TrackerConfig(min_hits=3))
    for t in range(5):
        poses = [at(a, (0, 0))]
        if t == 1:
            poses.append(at(person(rng), (3000, 3000)))  # a one-frame false positive
        ids = tracker.update(np.stack(poses), frame=t)
    assert ids == [0] and len(tracker.tracks) == 1


def test_crossing_people_keep_their_ids(rng):
    """Two people walk towards each other at 1.2 m/s on lines 0.5 m apart and pass."""
    a, b = person(rng), person(rng, 1.08)
    tracker = PoseTracker("coco17", TrackerConfig(min_hits=1))
    for t in range(90):
        x = -2000 + 40 * t
        poses = np.stack([at(a, (x, -250), 0.0) + rng.normal(0, 20, (17, 3)),
                          at(b, (-x, 250), np.pi) + rng.normal(0, 20, (17, 3))])
        order = rng.permutation(2)
        ids = tracker.update(poses[order], frame=t)
        assert [ids[list(order).index(k)] for k in range(2)] == [0, 1], t


def test_bone_length_gate_rejects_a_different_body(rng):
    child, adult = person(rng, 0.6), person(rng, 1.0)
    cfg = TrackerConfig(min_hits=1, shape_gate_mm=float("inf"), shape_weight=0.0)
    tracker = PoseTracker("coco17", cfg)
    for t in range(5):
        tracker.update(at(child, (0, 0))[None], frame=t)
    # an adult where the child is predicted: same root, bones 40 % longer -> not the child
    assert tracker.update(at(adult, (0, 0))[None], frame=5) == [1]
    loose = PoseTracker("coco17", TrackerConfig(min_hits=1, bone_gate=float("inf"), bone_weight=0.0,
                                                shape_gate_mm=float("inf"), shape_weight=0.0))
    for t in range(5):
        loose.update(at(child, (0, 0))[None], frame=t)
    assert loose.update(at(adult, (0, 0))[None], frame=5) == [0]


def test_bone_term_breaks_a_tie_in_position(rng):
    """Two tracks equally far from two detections: the bone lengths decide."""
    small, big = person(rng, 0.85), person(rng, 1.15)
    cfg = TrackerConfig(min_hits=1, shape_weight=0.0, shape_gate_mm=float("inf"), bone_gate=float("inf"))
    tracker = PoseTracker("coco17", cfg)
    for t in range(5):
        assert tracker.update(np.stack([at(small, (0, 0)), at(big, (600, 0))]), frame=t) == [0, 1]
    # both now stand halfway: position cannot tell them apart
    got = tracker.update(np.stack([at(big, (300, 0)), at(small, (300, 0))]), frame=5)
    assert got == [1, 0]


@pytest.mark.parametrize("gate, expected", [(150.0, [1]), (float("inf"), [0])])
def test_shape_gate_rejects_a_person_facing_another_way(rng, gate, expected):
    a = person(rng)
    tracker = PoseTracker("coco17", TrackerConfig(min_hits=1, shape_gate_mm=gate))
    for t in range(5):
        tracker.update(at(a, (0, 0), 0.0)[None], frame=t)
    # turned 180 deg in 33 ms (shoulders 36 cm, hips 20 cm from where they were): another person
    assert tracker.update(at(a, (0, 0), np.pi)[None], frame=5) == expected


def test_shape_term_breaks_a_tie_in_position(rng):
    a, b = person(rng), person(rng)
    tracker = PoseTracker("coco17", TrackerConfig(min_hits=1, bone_weight=0.0, bone_gate=float("inf")))
    for t in range(5):
        assert tracker.update(np.stack([at(a, (0, 0), 0.0), at(b, (600, 0), np.pi / 2)]), frame=t) == [0, 1]
    got = tracker.update(np.stack([at(b, (300, 0), np.pi / 2), at(a, (300, 0), 0.0)]), frame=5)
    assert got == [1, 0]


def test_roots_nan_joints_and_unknown_skeletons(rng):
    a = at(person(rng), (0, 0))
    tracker = PoseTracker("coco17", TrackerConfig(min_hits=1))
    holey = a.copy()
    holey[[0, 9, 15]] = np.nan
    assert tracker.update(a[None], roots=pose_root(a, COCO)[None], scores=[0.9], frame=0) == [0]
    assert tracker.update(holey[None], frame=1) == [0]
    toy = model_skeleton("toy4", 4)
    assert toy.num_joints == 4 and toy.limbs == ()
    assert model_skeleton("coco17", 17) is COCO
    t4 = PoseTracker(toy, TrackerConfig(min_hits=1))
    assert t4.update(np.zeros((1, 4, 3)), frame=0) == [0]


def test_birth_min_score(rng):
    tracker = PoseTracker("coco17", TrackerConfig(min_hits=1, birth_min_score=0.5))
    a = at(person(rng), (0, 0))
    assert tracker.update(a[None], scores=[0.3], frame=0) == [None]
    assert tracker.update(a[None], scores=[0.6], frame=1) == [0]
    assert tracker.update(a[None], scores=[0.1], frame=2) == [0]  # low scores still continue a track


def test_clear_errors(rng):
    tracker = PoseTracker("coco17")
    with pytest.raises(ValueError, match=r"poses: expected shape \(N, 17, 3\)"):
        tracker.update(np.zeros((2, 15, 3)))
    with pytest.raises(ValueError, match=r"roots: expected shape \(2, 3\)"):
        tracker.update(np.zeros((2, 17, 3)), roots=np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"scores: expected shape \(2,\)"):
        tracker.update(np.zeros((2, 17, 3)), scores=[1.0])
    with pytest.raises(ValueError, match="infinities"):
        tracker.update(np.full((1, 17, 3), np.inf))
    tracker.update(np.zeros((0, 17, 3)), frame=5)
    with pytest.raises(ValueError, match="after the previous frame 5"):
        tracker.update(np.zeros((0, 17, 3)), frame=5)
    tracker.reset()
    tracker.update(np.zeros((0, 17, 3)), frame=5)
    with pytest.raises(ValueError, match="TrackerConfig.min_hits"):
        TrackerConfig(min_hits=0)
    with pytest.raises(ValueError, match="TrackerConfig.gate"):
        TrackerConfig(gate=-1.0)
    with pytest.raises(ValueError, match="config: expected a TrackerConfig"):
        PoseTracker("coco17", {"min_hits": 1})  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="skeleton"):
        PoseTracker("nope")


def test_clear_mot_counts_switches_misses_and_false_positives(rng):
    T = 4
    a, b = at(person(rng), (0, 0)), at(person(rng), (2000, 0))
    gt = np.stack([np.stack([a, b])] * T)
    gt[3, 1] = np.nan  # b leaves
    ghost = at(person(rng), (5000, 5000))
    hyps = [([0, 1], np.stack([a, b])),
            ([1, 0], np.stack([a, b])),           # both swap: 2 switches
            ([1, None, 7], np.stack([a, b, ghost])),  # b not reported: a miss; the ghost: a false positive
            ([1], a[None])]
    m = te.clear_mot(gt, hyps)
    assert (m.ground_truth, m.id_switches, m.misses, m.false_positives, m.matches) == (7, 2, 1, 1, 6)
    assert m.mota == pytest.approx(1 - 4 / 7)
    assert m.motp_mm == pytest.approx(0.0)
    with pytest.raises(ValueError, match="one entry per frame"):
        te.clear_mot(gt, hyps[:2])


@pytest.fixture(scope="module")
def trials():
    folder = DATA / "mocap_cmu"
    if not folder.exists():
        pytest.skip(f"real data not available: {folder}")
    return te.load_trajectories(folder)


def test_sequences_keep_the_separation(trials):
    rng = np.random.default_rng(0)
    gt = te.make_sequence(trials, te.SequenceConfig(people=4, frames=90, min_separation_mm=500), rng)
    assert gt.shape == (90, 4, 17, 3)
    assert 500 - 1e-6 <= te.min_separation(gt) <= 525 + 1e-6
    speed = np.linalg.norm(np.diff(pose_root(gt, COCO)[..., :2], axis=0), axis=-1) * 30
    assert np.nanmedian(speed) > 100  # people move (mm/s)


def test_zero_id_switches_at_half_a_metre_on_noisy_mocap_sequences(trials):
    """The target: no id switch while people stay >= 0.5 m apart, with missed detections, false
    positives and joint noise; the greedy nearest-root tracker does switch on the same data."""
    results = te.evaluate([500.0], {"pose": te.pose_tracker(), "greedy": te.greedy_root_tracker()}, sequences=3,
                          config=te.SequenceConfig(frames=120), seed=7, trials=trials)
    pose, greedy = results[0].trackers["pose"], results[0].trackers["greedy"]
    assert pose.min_separation_mm >= 500 - 1e-6
    assert pose.id_switches == 0
    assert pose.mota > 0.85 and pose.motp_mm < 100
    assert greedy.id_switches > 0


def test_track_eval_command(trials, capsys):
    from fastervoxelpose.cli import main

    assert main(["track-eval", "--sequences", "1", "--separations", "0.5", "--frames", "40", "--no-baselines",
                 "--tracker", "measurement_mm=60", "min_hits=2"]) == 0
    out = capsys.readouterr().out
    assert "| 0.50 m | PoseTracker, measurement_mm=60, min_hits=2 |" in out and "1 sequences x 4 people" in out
    assert main(["track-eval", "--tracker", "nope=1"]) == 2
    assert "--tracker" in capsys.readouterr().err
    assert main(["track-eval", "--miss", "1.5"]) == 2
    assert "--miss" in capsys.readouterr().err
