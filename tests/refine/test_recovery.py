"""Proposals recovered from the 2D people no proposal explains (fastervoxelpose.refine.recovery):
a missed person found from two views to < 1 mm, a ghost of two people not made, a third view
that images the place and shows no one vetoes it, and the slots the models give them
(fastervoxelpose.core.proposal_gates.recovered_proposals)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fastervoxelpose import CameraRig, HeatmapGeometry
from fastervoxelpose.core.proposal_gates import RecoveringGate, recovered_proposals
from fastervoxelpose.core.skeletons import get_skeleton
from fastervoxelpose.refine import FrameGate, HeatmapEvidence, RefineConfig, Refiner
from fastervoxelpose.refine.association import flip_pairs
from fastervoxelpose.refine.recovery import recovered_roots
from fastervoxelpose.refine.triangulation import RigArrays

from conftest import Recovering
from test_refine import detections, evidence, hip_root, shelf_scene, two_people_two_views  # noqa: F401


def recover(rig: CameraRig, roots: np.ndarray, ev, **config) -> np.ndarray:
    gate = Refiner(rig, "coco17", RefineConfig(**config), root_joints=(11, 12)).proposal_gate(ev)
    assert isinstance(gate, FrameGate) and isinstance(gate, RecoveringGate)
    return gate.recover(roots)


def test_a_person_no_proposal_explains_is_recovered(shelf_scene, rng: np.random.Generator) -> None:
    """Three people, proposals on two of them (40 mm root errors): the third one's root comes back
    from the 2D people within 1 mm; with a proposal on everyone, or ``recover=False``, none; a
    proposal 600 mm from the missed person does not explain it."""
    rig, people = shelf_scene
    ev = evidence(detections(rig, people))
    roots = np.stack([hip_root(p) + rng.normal(0, 40, 3) for p in people])
    got = recover(rig, roots[:2], ev)
    assert got.shape == (1, 3) and np.linalg.norm(got[0] - hip_root(people[2])) < 1.0
    assert recover(rig, roots, ev).shape == (0, 3)
    assert recover(rig, roots[:2], ev, recover=False).shape == (0, 3)
    beside = np.concatenate([roots[:2], [hip_root(people[2]) + [600.0, 0.0, 0.0]]])
    np.testing.assert_allclose(recover(rig, beside, ev), got, atol=1e-9)
    # none at all: every person, best first, each once
    every = recover(rig, np.zeros((0, 3)), ev)
    assert len(every) == 3
    assert sorted(int(np.argmin([np.linalg.norm(r - hip_root(p)) for p in people])) for r in every) == [0, 1, 2]


def test_detector_noise_and_a_swap_still_recover_the_person(shelf_scene, rng: np.random.Generator) -> None:
    """2D joints 1 % of the person's size off and a whole left/right swap in one view: the
    median residual still agrees, and the root comes back within 30 mm."""
    rig, people = shelf_scene
    views = detections(rig, people)
    for v in views:
        size = np.ptp(v[:, :, :2], axis=1).max(axis=-1)                             # (P,)
        v[:, :, :2] += rng.normal(0, 1, v[:, :, :2].shape) * 0.01 * size[:, None, None]
    views[1][2] = views[1][2][list(get_skeleton("coco17").flip)]
    roots = np.stack([hip_root(p) for p in people[:2]])
    got = recover(rig, roots, evidence(views))
    assert got.shape == (1, 3) and np.linalg.norm(got[0] - hip_root(people[2])) < 30.0


def test_the_ghosts_of_two_people_in_two_views_are_not_proposed() -> None:
    """The classic set-up, both people missed: the two people come back, not the two ghosts (one
    person's rays in one view with the other's in the other, which do not meet joint by joint)."""
    rig, a, b, views = two_people_two_views()
    got = recover(rig, np.zeros((0, 3)), evidence(views))
    assert len(got) == 2
    for person in (a, b):
        assert np.linalg.norm(got - hip_root(person), axis=1).min() < 1.0


def test_a_view_that_images_the_place_and_shows_no_one_vetoes(shelf_scene) -> None:
    """Only views 0 and 1 show the missed person. Views 2-4 image its place and show no one
    there: no proposal (a ghost of two people looks the same). Made small, so that their images
    do not hold it, they are not asked, and the person is recovered."""
    rig, people = shelf_scene
    views = detections(rig, people)
    for v in (2, 3, 4):
        views[v] = views[v][:2]
    ev = evidence(views)
    roots = np.stack([hip_root(p) for p in people[:2]])
    assert recover(rig, roots, ev).shape == (0, 3)
    small = CameraRig([c if v < 2 else dataclasses.replace(c, image_size=(8, 8)) for v, c in enumerate(rig)])
    got = recover(small, roots, ev)
    assert got.shape == (1, 3) and np.linalg.norm(got[0] - hip_root(people[2])) < 1.0
    cams = RigArrays.from_rig(small)
    direct = recovered_roots(cams, roots, ev, (11, 12), small.image_sizes, flip_pairs("coco17"), min_joints=18)
    assert direct.shape == (0, 3), "17 joints cannot share 18"


def test_heatmap_evidence_and_the_ungated_frame_gate(shelf_scene, rng: np.random.Generator) -> None:
    """Heatmaps have no 2D people: nothing recovered. ``gating=False`` keeps every root, and
    recovers as the gate would (a ghost proposal there explains no one)."""
    rig, people = shelf_scene
    geometry = HeatmapGeometry.letterbox((1032, 776), (800, 608), (200, 152))
    hm = HeatmapEvidence(np.zeros((len(rig), 152, 200, 17), np.float32), geometry)
    refiner = Refiner(rig, "coco17", root_joints=(11, 12))
    assert refiner.proposal_gate(hm).recover(np.zeros((0, 3))).shape == (0, 3)
    ev = evidence(detections(rig, people))
    ghost = hip_root(people[2]) + [0.0, 0.0, 2500.0]                 # above the person: no 2D root there
    roots = np.stack([hip_root(people[0]), hip_root(people[1]), ghost])
    ungated = refiner.proposal_gate(ev, gating=False)
    assert ungated(roots).tolist() == [True] * 3
    assert refiner.proposal_gate(ev)(roots).tolist() == [True, True, False]
    np.testing.assert_allclose(ungated.recover(roots), refiner.proposal_gate(ev).recover(roots[:2]))


def test_recovered_proposals_take_free_slots_then_new_ones() -> None:
    """Free slots first, then slots added to every frame; roots outside the space dropped; cells
    are the roots' bird's-eye cells; a plain gate recovers nothing; a bad answer is named."""
    origin, spacing, shape = (0.0, 0.0, 0.0), (100.0, 100.0, 100.0), (10, 10, 5)
    roots = np.zeros((2, 3, 3))
    valid = np.array([[True, False, True], [True, True, True]])
    cells = np.zeros((2, 3, 2), np.int64)
    inside, outside = [420.0, 260.0, 100.0], [2000.0, 0.0, 100.0]
    gates = [Recovering(np.array([inside, outside])), Recovering(np.array([inside, inside]))]
    r, v, c, rec = recovered_proposals(gates, roots, valid, cells, origin, spacing, shape)
    assert r.shape == (2, 5, 3) and v.shape == rec.shape == (2, 5) and c.shape == (2, 5, 2)
    assert rec.tolist() == [[False, True, False, False, False], [False, False, False, True, True]]
    assert v.tolist() == [[True, True, True, False, False], [True] * 5]
    np.testing.assert_array_equal(r[0, 1], inside)
    assert c[0, 1].tolist() == [4, 3] and c[1, 4].tolist() == [4, 3]
    same = recovered_proposals([lambda x: np.ones(len(x), bool), None], roots, valid, cells, origin, spacing, shape)
    assert same[0].shape == (2, 3, 3) and not same[3].any()
    with pytest.raises(ValueError, match=r"proposal_gates\[0\].recover: expected \(M, 3\)"):
        recovered_proposals([Recovering(np.zeros(3)), None], roots, valid, cells, origin, spacing, shape)
