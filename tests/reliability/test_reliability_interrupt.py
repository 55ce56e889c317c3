"""Reliability, interruption: a checkpoint write that fails part-way (disk full, simulated at each
file of the checkpoint) never damages the previous checkpoint, and resuming from it ends with the
weights of an uninterrupted run. Inference JSONL: when the disk fills (a real file-size limit, so
the kernel really writes part of a line) the writer cuts the file back to whole lines; a SIGKILL
inside the write of a line longer than a page can tear that line (Linux stops a write at a page
boundary on a fatal signal), leaving whole lines plus the torn start of the next, which
read_jsonl drops. SIGKILL during training then ``--resume`` is
tests/training/test_training.py::test_resume_after_sigkill_gives_the_uninterrupted_weights."""

from __future__ import annotations

import errno
import json
import os
import random
import resource
import signal
import time
from pathlib import Path
from typing import Any

import pytest
import torch

from fastervoxelpose.io.checkpoints import load_checkpoint
from fastervoxelpose.io.results import JsonlWriter, read_jsonl
from fastervoxelpose.training import Trainer, latest_checkpoint, load_config
from fastervoxelpose.training import checkpointing
from fastervoxelpose.training.checkpointing import list_checkpoints, load_training_checkpoint

from test_training import assert_same, weights, write_config

RUN = {"steps": 3, "checkpoint_every": 2, "batch_size": 1}


@pytest.fixture(autouse=True)
def _restore_torch_threads():
    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def straight(tmp_path_factory) -> dict[str, torch.Tensor]:
    tmp = tmp_path_factory.mktemp("straight")
    cfg = load_config(write_config(tmp, run=RUN), {"run.output_dir": str(tmp / "run")})
    return weights(Trainer(cfg).train().final_path)


def _disk_full(path: Path) -> None:
    """What a full disk does: part of the file reaches it, then the write fails."""
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    raise OSError(errno.ENOSPC, "No space left on device (simulated)", str(path))


def _inject(monkeypatch: pytest.MonkeyPatch, target: str, step: int) -> None:
    in_step = f"step-{step:08d}.tmp-"
    if target == "model.safetensors":
        real = checkpointing.save_checkpoint

        def save_checkpoint(model: Any, path: Any, extra: Any = None) -> None:
            real(model, path, extra)
            if in_step in str(path):
                _disk_full(Path(path))
        monkeypatch.setattr(checkpointing, "save_checkpoint", save_checkpoint)
    elif target == "optimizer.pt":
        real_save = torch.save

        def save(obj: Any, f: Any, *args: Any, **kwargs: Any) -> None:
            real_save(obj, f, *args, **kwargs)
            if in_step in str(f):
                _disk_full(Path(f))
        monkeypatch.setattr(checkpointing.torch, "save", save)
    else:
        real_write = Path.write_text

        def write_text(self: Path, data: str, *args: Any, **kwargs: Any) -> int:
            n = real_write(self, data, *args, **kwargs)
            if in_step in str(self) and self.name == target:
                _disk_full(self)
            return n
        monkeypatch.setattr(Path, "write_text", write_text)


@pytest.mark.parametrize("target", ["model.safetensors", "optimizer.pt", "meta.json"])
def test_a_failed_checkpoint_write_keeps_the_previous_one_and_resume_matches(tmp_path, monkeypatch, straight,
                                                                             target):
    config = write_config(tmp_path, run=RUN)
    run = tmp_path / "run"
    with monkeypatch.context() as patch:
        _inject(patch, target, step=3)
        with pytest.raises(OSError, match="No space left on device"):
            Trainer(load_config(config, {"run.output_dir": str(run)})).train()
    # The previous checkpoint is complete, named by latest.json, and loads on its own.
    assert [s for s, _ in list_checkpoints(run)] == [2]
    assert json.loads((run / "checkpoints" / "latest.json").read_text()) == {"step": 2, "path": "step-00000002"}
    folder = latest_checkpoint(run)
    assert folder is not None and sorted(p.name for p in folder.iterdir()) == ["meta.json", "model.safetensors",
                                                                                  "optimizer.pt"]
    probe = load_checkpoint(folder / "model.safetensors")
    assert load_training_checkpoint(folder, probe, {})["step"] == 2
    assert not (run / "final.safetensors").exists()
    # Resuming (the disk has room again) removes the partial folder and ends where a straight run ends.
    resumed = Trainer(load_config(config, {"run.output_dir": str(run)})).train(resume=True)
    assert_same(weights(resumed.final_path), straight)
    assert not list((run / "checkpoints").glob("*.tmp-*"))


def _write_until_stopped(path: Path, limit: int, seed: int, report: int) -> None:
    """In a forked child: writes frames of random sizes (1 to 9000 joints) until the file size
    limit (when given) makes a write fail; reports how many lines were written; never returns."""
    code = 1
    try:
        if limit:
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
            resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))
        rng = random.Random(seed)
        written = 0
        try:
            with JsonlWriter(path) as w:
                for i in range(10 ** 9):
                    w.write({"frame": i, "people": [{"joints": [[rng.random()] * 3] * rng.choice([1, 17, 900, 9000])}]})
                    written += 1
        except OSError as exc:
            os.write(report, f"{written} {exc.errno}".encode())
            code = 0
    finally:
        os._exit(code)


def _fork(path: Path, limit: int, seed: int) -> tuple[int, int]:
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child never returns
        os.close(read)
        _write_until_stopped(path, limit, seed, write)
    os.close(write)
    return pid, read


def _whole_lines(path: Path, torn_allowed: bool) -> list[dict[str, Any]]:
    """The file's lines, which must be consecutive frames; read_jsonl returns exactly them. An
    unterminated tail (``torn_allowed``) must be the start of the next frame."""
    data = path.read_bytes()
    body, _, tail = data.rpartition(b"\n")
    frames = [json.loads(line) for line in body.decode().splitlines()] if body or data.endswith(b"\n") else []
    assert [f["frame"] for f in frames] == list(range(len(frames)))
    if tail:
        assert torn_allowed, f"truncated last line: ...{tail[-40:]!r}"
        assert tail.startswith(f'{{"frame":{len(frames)},'.encode()), tail[:40]
    assert read_jsonl(path) == frames
    return frames


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork and RLIMIT_FSIZE (POSIX)")
@pytest.mark.parametrize("limit", [50_000, 333_333, 1_000_003])
def test_a_full_disk_never_leaves_a_truncated_jsonl_line(tmp_path, limit):
    out = tmp_path / "poses.jsonl"
    pid, report = _fork(out, limit, 1)
    _, status = os.waitpid(pid, 0)
    message = os.read(report, 100).decode()
    os.close(report)
    assert os.waitstatus_to_exitcode(status) == 0, message
    written, code = map(int, message.split())
    assert code == errno.EFBIG and out.stat().st_size <= limit
    frames = _whole_lines(out, torn_allowed=False)  # the writer cut the torn line back
    assert len(frames) == written


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork (POSIX)")
def test_sigkill_mid_stream_leaves_whole_lines_and_at_most_a_torn_tail_that_reading_drops(tmp_path):
    for attempt in range(8):
        out = tmp_path / f"poses{attempt}.jsonl"
        pid, report = _fork(out, 0, attempt)
        os.close(report)
        deadline = time.time() + 30
        try:
            while not out.exists() or out.stat().st_size < 1_200_000 + attempt * 150_000:  # lines <= 0.6 MB
                assert os.waitpid(pid, os.WNOHANG) == (0, 0), "the writer died"
                assert time.time() < deadline
                time.sleep(0.002 * attempt)
        finally:
            os.kill(pid, signal.SIGKILL)
            _, status = os.waitpid(pid, 0)
        assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGKILL
        assert len(_whole_lines(out, torn_allowed=True)) > 0
