"""Pipeline: same results as the model frame by frame, order, errors with the frame, shutdown."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import torch

from fastervoxelpose import FasterVoxelPose, Pipeline, TrackerConfig
from fastervoxelpose.io.sources import FrameInput
from fastervoxelpose.runtime.pipeline import FrameFeed, InferenceStats, PipelineStats, run_inference

from test_models_support import batch, panoptic_rig
from runtime_support import model, rig  # noqa: F401 (fixtures)


@pytest.fixture(scope="module")
def frames(rig, model):
    hm, _, _ = batch(rig, model.config, [2, 1, 3, 2, 1, 2], seed=3)
    return [FrameInput(10 + i, hm[i]) for i in range(len(hm))]


def reference(model, rig, frames):
    with torch.no_grad():
        return [model(f.heatmaps[None], rig) for f in frames]


def test_prepare_then_forward_is_forward(model, rig, frames):
    x = frames[0].heatmaps[None]
    with torch.no_grad():
        a = model(x, rig)
        b = model(model.prepare(x, rig), rig)
    for name in ("poses", "scores", "valid", "roots", "boxes", "bev_heatmap"):
        assert torch.equal(getattr(a, name), getattr(b, name)), name
    other = panoptic_rig()
    other = type(other)(other.cameras[:4])
    with pytest.raises(ValueError, match="PreparedInput"):
        model(model.prepare(x, rig), other)


@pytest.mark.parametrize("overlap", [True, False])
def test_run_matches_the_model_frame_by_frame_in_order(model, rig, frames, overlap):
    expected = reference(model, rig, frames)
    seen = []
    with Pipeline(model, rig, overlap=overlap, queue_size=1, refine="none") as pipe:
        results = list(pipe.run(iter(frames), callback=seen.append))
        stats = pipe.stats
    assert [r.frame for r in results] == [f.frame for f in frames]
    assert [r.index for r in results] == list(range(len(frames)))
    assert seen == results
    for r, e in zip(results, expected):
        assert torch.equal(r.output.poses, e.poses) and torch.equal(r.output.scores, e.scores)
        assert len(r.people) == int(e.valid.sum())
        assert r.latency_s >= r.network_s > 0 and r.prepare_s > 0
    assert stats.frames == len(frames) and stats.fps > 0 and len(stats.latencies_s) == len(frames)
    assert "frames/s" in stats.text()


def test_run_inference_and_the_pipeline_keep_one_kind_of_stats(model, rig, frames):
    """run_inference returns the stats its Pipeline kept: what infer prints, with the latencies."""
    slow = [0.0]

    def source():
        for f in frames:
            t0 = time.perf_counter()
            while time.perf_counter() - t0 < 0.02:  # a reader taking 20 ms per frame
                pass
            slow[0] += time.perf_counter() - t0
            yield f

    stats = run_inference(model, rig, source(), track=False, refine="none")
    assert isinstance(stats, InferenceStats) and PipelineStats is InferenceStats
    assert stats.frames == len(frames) and stats.people == sum(int(e.valid.sum()) for e in reference(model, rig, frames))
    assert len(stats.latencies_s) == len(stats.prepare_s) == len(stats.network_s) == len(frames)
    assert stats.model_s == pytest.approx(sum(stats.prepare_s) + sum(stats.network_s))
    assert slow[0] <= stats.input_s < stats.total_s and stats.refine_s >= 0
    line = stats.text()
    for part in (f"{len(frames)} frames", "frames/s", "input", "model", "refine and track", "latency median", "p95"):
        assert part in line, (part, line)
    assert "0 frames, 0 people" in InferenceStats().text() and "latency" not in InferenceStats().text()


def test_process_and_tracking_ids(model, rig, frames):
    with Pipeline(model, rig, refine="none") as pipe:  # the default: min_hits 3
        one = pipe.process(frames[0].heatmaps, index=0)
        expected = reference(model, rig, frames[:1])[0]
        assert torch.equal(one.output.poses, expected.poses)
        pipe.reset()
        # the same scene three times: its people are confirmed at the third frame (min_hits 3)
        ids = [[p.id for p in pipe.process(FrameInput(i, frames[0].heatmaps)).people] for i in range(3)]
    assert ids[0] == ids[1] == [None] * len(ids[0])
    assert sorted(ids[2]) == list(range(len(ids[0])))
    assert one.to_json()["frame"] == 0
    with Pipeline(model, rig, tracker_config=TrackerConfig(min_hits=1), refine="none") as pipe:  # ids from the first frame
        assert sorted(p.id for p in pipe.process(frames[0]).people) == list(range(len(ids[0])))


def test_source_error_reaches_the_caller_with_the_frame(model, rig, frames):
    def source():
        yield from frames[:2]
        raise OSError("camera unplugged")

    got = []
    with Pipeline(model, rig) as pipe:
        with pytest.raises(OSError, match="camera unplugged") as info:
            for r in pipe.run(source()):
                got.append(r.frame)
    assert got == [10, 11]
    assert any("frame index 2" in n and "source" in n for n in info.value.__notes__)


def test_bad_frame_error_names_the_frame(model, rig, frames):
    bad = FrameInput(99, np.zeros((3, 4, 5), np.float32))
    with Pipeline(model, rig) as pipe:
        with pytest.raises(ValueError, match="frame: expected") as info:
            list(pipe.run([frames[0], bad, frames[1]]))
    assert any("frame index 1 (frame 99)" in n for n in info.value.__notes__)


def test_network_error_and_tracker_error_propagate(model, rig, frames):
    backwards = [frames[1], FrameInput(5, frames[2].heatmaps)]  # frame numbers must increase for tracking
    with Pipeline(model, rig) as pipe:
        with pytest.raises(ValueError, match="frame: expected a number after") as info:
            list(pipe.run(backwards))
        assert any("networks stage of frame index 1" in n for n in info.value.__notes__)
        # the pipeline is usable again after a failed run
        pipe.reset()
        assert len(list(pipe.run(frames[:2]))) == 2


def test_leaving_early_and_close_stop_the_worker(model, rig, frames):
    pulled = []

    def endless():
        i = 0
        while True:
            pulled.append(i)
            yield FrameInput(i, frames[i % len(frames)].heatmaps)
            i += 1

    pipe = Pipeline(model, rig, queue_size=1)
    before = threading.active_count()
    it = pipe.run(endless())
    first = next(it)
    assert first.frame == 0
    time.sleep(0.2)
    assert len(pulled) <= 4  # bounded: the queue holds one prepared frame, the worker one more
    it.close()  # leaving the loop early
    assert threading.active_count() <= before
    pipe.close()
    with pytest.raises(ValueError, match="closed"):
        pipe.process(frames[0])


def test_leaving_early_while_the_source_waits_does_not_hang(model, rig, frames):
    feed = FrameFeed()
    feed.put(frames[0])  # one frame, then the camera goes quiet (no close)
    with Pipeline(model, rig, stop_timeout_s=0.3) as pipe:
        it = pipe.run(feed)
        assert next(it).frame == frames[0].frame
        start = time.perf_counter()
        it.close()  # leaving the loop while the worker waits in the source
        assert time.perf_counter() - start < 2.0
        assert len(list(pipe.run(frames[1:3]))) == 2  # the pipeline is free again
    feed.put(frames[1])  # the worker takes it, sees the stop and ends
    feed.close()


def test_frame_feed_push_source(model, rig, frames):
    feed = FrameFeed(maxsize=2)

    def camera():
        for f in frames[:4]:
            feed.put(f)
        feed.close()

    thread = threading.Thread(target=camera)
    with Pipeline(model, rig) as pipe:
        thread.start()
        assert [r.frame for r in pipe.run(feed)] == [f.frame for f in frames[:4]]
    thread.join()
    with pytest.raises(ValueError, match="closed"):
        feed.put(frames[0])


def test_one_run_at_a_time_and_argument_errors(model, rig, frames):
    with Pipeline(model, rig) as pipe:
        it = pipe.run(frames)
        next(it)
        with pytest.raises(RuntimeError, match="in progress"):
            pipe.run(frames)
        with pytest.raises(RuntimeError, match="in progress"):
            pipe.process(frames[0])
        it.close()
    with pytest.raises(ValueError, match="queue_size"):
        Pipeline(model, rig, queue_size=0)
    with pytest.raises(ValueError, match="refine: expected one of"):
        Pipeline(model, rig, refine="all")
    with pytest.raises(ValueError, match="model"):
        Pipeline("shelf", rig)  # type: ignore[arg-type]


def test_tracking_doc_examples_run(model, rig, frames, capsys):
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[2] / "docs" / "TRACKING.md").read_text()
    tracker_block, pipeline_block = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    exec(compile(tracker_block, "docs/TRACKING.md tracker", "exec"), {})
    assert capsys.readouterr().out.strip() == "[0, 1]"
    exec(compile(pipeline_block, "docs/TRACKING.md pipeline", "exec"),
         {"model": model, "rig": rig, "frames": frames[:3]})
    out = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in out[:3]] == ["10", "11", "12"] and "frames/s" in out[3]
