"""Frame workers: the serial run's people and ids, in order; deferred rendering; a frame's error
with the frame named; a dead worker; the infer options that choose them."""

from __future__ import annotations

import argparse
import os
import signal

import numpy as np
import pytest
import torch

from fastervoxelpose import FasterVoxelPose, TrackerConfig
from fastervoxelpose.cli.infer import MIN_WORKER_FRAMES, frame_workers
from fastervoxelpose.core.geometry import HeatmapGeometry
from fastervoxelpose.io.sources import FrameInput, KeypointRenderer
from fastervoxelpose.runtime.frame_workers import WorkerDied, run_in_workers
from fastervoxelpose.runtime.pipeline import run_inference
from fastervoxelpose.tracking.tracker import PoseTracker, model_skeleton

from conftest import infer_until_lines_then_sigterm
from test_models_support import batch, small_config
from runtime_support import model, rig  # noqa: F401 (fixtures)


@pytest.fixture(scope="module")
def frames(rig, model):
    hm, _, _ = batch(rig, model.config, [2, 1, 3, 2, 1, 2, 3, 1], seed=3)
    return [FrameInput(10 + i, hm[i].permute(0, 2, 3, 1).contiguous().numpy()) for i in range(len(hm))]


def _people(results):
    return [(r.frame, [(p.id, round(p.score, 6), p.joints.round(4).tolist()) for p in r.people]) for r in results]


def test_workers_give_the_serial_people_and_ids_in_order(model, rig, frames):
    refine = "none"  # the random model's people are ghosts to the verification: the CLI test below refines
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the workers' thread count, so that the sums are the same
    try:
        serial, parallel, items = [], [], []
        ids_at_once = TrackerConfig(min_hits=1)
        run_inference(model, rig, frames, lambda r, f: serial.append(r), refine=refine, tracker_config=ids_at_once)
        tracker = PoseTracker(model_skeleton(model.config.skeleton, model.config.num_joints), ids_at_once)
        stats = run_in_workers(model, rig, frames, 2, lambda r, f: (parallel.append(r), items.append(f)), tracker,
                               refine=refine)
    finally:
        torch.set_num_threads(threads)
    assert _people(parallel) == _people(serial)
    assert [r.index for r in parallel] == list(range(len(frames)))
    assert [f.frame for f in items] == [f.frame for f in frames]  # the frames themselves, for the outputs
    assert any(p.id is not None for r in parallel for p in r.people)  # the tracker ran, here
    assert all(r.output is None for r in parallel)
    assert stats.frames == len(frames) and stats.people == sum(len(r.people) for r in serial)
    assert stats.network_s and all(t > 0 for t in stats.network_s)


def test_deferred_rendering_renders_in_the_worker(rig):
    torch.manual_seed(1)
    model = FasterVoxelPose(small_config(num_joints=17, skeleton="coco17", root_joints=(11, 12), min_score=-1.0)).eval()
    geometry = model.config.heatmap_geometry
    render = KeypointRenderer(geometry, "coco17", "coco17", 2.0, 0.1)
    rng = np.random.default_rng(0)
    w, h = geometry.image_size
    views = [np.concatenate([rng.uniform([0, 0], [w, h], (1, 17, 2)), np.ones((1, 17, 1))], -1)
             for _ in range(len(rig))]
    deferred = FrameInput(3, None, views, "coco17", render=render)
    eager = deferred.rendered()
    assert deferred.heatmaps is None and eager.heatmaps.shape[0] == len(rig) and eager.heatmaps.max() > 0.5
    assert eager.rendered() is eager
    out_deferred, out_eager = [], []
    run_in_workers(model, rig, [deferred], 1, lambda r, f: out_deferred.append(r), refine="none")
    run_inference(model, rig, [eager], lambda r, f: out_eager.append(r), track=False, refine="none")
    assert [len(r.people) for r in out_deferred] == [len(r.people) for r in out_eager]
    for a, b in zip(out_deferred[0].people, out_eager[0].people):
        np.testing.assert_allclose(a.joints, b.joints, atol=1e-3)
    serial = []  # a serial run renders a deferred frame itself
    run_inference(model, rig, [deferred], lambda r, f: serial.append(r), track=False, refine="none")
    assert [p.score for p in serial[0].people] == [p.score for p in out_eager[0].people]


def test_a_frames_error_names_the_frame(model, rig, frames):
    bad = [frames[0], FrameInput(77, np.zeros((2, 5, 5, 3), np.float32)), frames[1]]
    got = []
    with pytest.raises(ValueError) as info:
        run_in_workers(model, rig, bad, 2, lambda r, f: got.append(r.frame))
    assert "frame index 1 (frame 77)" in " ".join(getattr(info.value, "__notes__", []))
    assert got == [frames[0].frame]
    with pytest.raises(ValueError, match="workers: expected an integer >= 1"):
        run_in_workers(model, rig, frames, 0)


def test_a_dead_worker_stops_the_run(model, rig, frames):
    import multiprocessing

    def kill_one(result, frame):
        if result.index == 0:
            os.kill(multiprocessing.active_children()[0].pid, signal.SIGKILL)

    many = frames * 4
    with pytest.raises(WorkerDied, match="ended with exit code -9"):
        run_in_workers(model, rig, many, 2, kill_one)
    assert not multiprocessing.active_children()  # the other worker was stopped


def test_infer_with_frame_workers_writes_what_one_thread_writes(tmp_path):
    """The Shelf-style folder through ``infer``: refinement, tracking and deferred rendering in
    the workers give the JSONL of the one-thread run, byte for byte."""
    import subprocess
    import sys
    from pathlib import Path

    from fastervoxelpose.cli import main

    root = Path(__file__).resolve().parents[2]
    done = subprocess.run([sys.executable, str(root / "scripts" / "make_shelf_keypoints.py"), str(tmp_path / "kp"),
                           "--frames", "12", "--people", "3"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    common = ["infer", "--rig", "builtin:shelf", "--keypoints", str(tmp_path / "kp"), "--skeleton", "coco17",
              "--model", "universal_cpu", "--no-progress", "--track-min-hits", "1"]
    threads = torch.get_num_threads()
    try:
        assert main([*common, "--threads", "1", "--out", str(tmp_path / "one.jsonl")]) == 0
        assert main([*common, "--threads", "2", "--parallel", "frames", "--out", str(tmp_path / "two.jsonl")]) == 0
    finally:
        torch.set_num_threads(threads)
    one, two = (tmp_path / "one.jsonl").read_text(), (tmp_path / "two.jsonl").read_text()
    assert one == two and len(one.splitlines()) == 12
    assert '"id":0' in one.replace(" ", "") and '"confidence"' in one  # tracked and refined


def _args(**kw):
    base = dict(parallel="auto", threads=2, device="cpu")
    return argparse.Namespace(**{**base, **kw})


def test_infer_chooses_frame_workers_for_long_cpu_runs():
    assert frame_workers(_args(), MIN_WORKER_FRAMES, False)[0] == 2
    assert frame_workers(_args(), MIN_WORKER_FRAMES - 1, False)[0] == 0
    assert frame_workers(_args(threads=1), 1000, False) == (0, "one core")
    assert frame_workers(_args(), 1000, True) == (0, "--pictures")
    assert frame_workers(_args(parallel="threads"), 1000, False)[0] == 0
    assert frame_workers(_args(parallel="frames", threads=1), 5, False)[0] == 1
    assert frame_workers(_args(device="cuda"), 1000, False)[0] == 0
    assert frame_workers(_args(images="imgs"), 1000, False) == (0, "--images: the 2D network runs in this process")
    assert frame_workers(_args(videos=["a.mp4"]), 1000, False)[0] == 0
    with pytest.raises(ValueError, match="--parallel frames: --pictures"):
        frame_workers(_args(parallel="frames"), 1000, True)
    with pytest.raises(ValueError, match="--parallel frames: runs on the CPU"):
        frame_workers(_args(parallel="frames", device="cuda"), 1000, False)


def test_keypoint_renderer_pickles():
    import pickle

    geometry = HeatmapGeometry.letterbox((360, 288), (200, 160))
    render = KeypointRenderer(geometry, "coco17", "coco17", 3.0, 0.1)
    views = [np.concatenate([np.full((1, 17, 2), 100.0), np.ones((1, 17, 1))], -1)] * 2
    back = pickle.loads(pickle.dumps(render))
    np.testing.assert_array_equal(back(views), render(views))
    assert render(views).max() > 0.9


def test_sigterm_with_frame_workers_keeps_the_frames_done_and_resume_completes_the_run(tmp_path):
    """``infer --parallel frames`` in a child process, SIGTERM once 2 frames are written: exit 143,
    whole lines, no worker left behind; ``--resume`` then writes what an uninterrupted run writes."""
    import subprocess
    import sys
    import time
    import uuid
    from pathlib import Path

    from fastervoxelpose.cli import main

    root = Path(__file__).resolve().parents[2]
    done = subprocess.run([sys.executable, str(root / "scripts" / "make_shelf_keypoints.py"), str(tmp_path / "kp"),
                           "--frames", "40", "--people", "2"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    out = tmp_path / "poses.jsonl"
    common = ["infer", "--rig", "builtin:shelf", "--keypoints", str(tmp_path / "kp"), "--skeleton", "coco17",
              "--model", "universal_cpu", "--no-progress"]
    argv = [*common, "--threads", "2", "--parallel", "frames", "--out", str(out)]
    mark = uuid.uuid4().hex
    returncode, err = infer_until_lines_then_sigterm(argv, out, env={"FVP_TEST_RUN": mark})
    assert returncode == 143, err
    assert "interrupted after" in err and out.read_text().endswith("\n")
    kept = len(out.read_text().splitlines())
    assert 2 <= kept < 40

    def ours() -> list[str]:  # processes that inherited the run's mark: its workers, if any are left
        found = []
        for environ in Path("/proc").glob("[0-9]*/environ"):
            try:
                if f"FVP_TEST_RUN={mark}".encode() in environ.read_bytes():
                    found.append(environ.parent.name)
            except OSError:
                continue
        return found

    deadline = time.time() + 10
    while ours() and time.time() < deadline:
        time.sleep(0.1)
    assert not ours()
    threads = torch.get_num_threads()
    try:
        assert main([*argv, "--resume"]) == 0
        full = tmp_path / "full.jsonl"
        assert main([*common, "--threads", "1", "--parallel", "threads", "--out", str(full)]) == 0
    finally:
        torch.set_num_threads(threads)
    assert out.read_text() == full.read_text()


_START_AND_WAIT = """
import signal
import time
from fastervoxelpose.runtime.frame_workers import FrameWorkers
if __name__ == "__main__":
    # as in a terminal: a test runner started in the background inherits SIGINT ignored
    signal.signal(signal.SIGINT, signal.default_int_handler)
    print("starting", flush=True)
    try:
        with FrameWorkers(2):
            time.sleep(60)
    except KeyboardInterrupt:
        print("interrupted", flush=True)
"""


@pytest.mark.parametrize("delay_s", [0.3, 1.5])
def test_ctrl_c_while_workers_start_stops_them_without_their_tracebacks(tmp_path, delay_s):
    """Ctrl-C reaches the whole process group, the workers too, while they are still importing
    torch: the parent alone handles it."""
    import subprocess
    import sys
    import time

    script = tmp_path / "start.py"
    script.write_text(_START_AND_WAIT)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, env=env)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "starting"
    time.sleep(delay_s)
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does
    out, err = proc.communicate(timeout=60)
    assert out.strip() == "interrupted" and proc.returncode == 0
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
