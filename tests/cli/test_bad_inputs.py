"""The "bad inputs" suite: what a new user gets for inputs, files and options that are wrong.

Each case names its expected class of outcome:

* ``error``: exit code 2 and ONE line on stderr, naming the argument and containing ``expect``
  (no traceback); no output file created or changed;
* ``warning``: exit code 0 and a logged warning containing ``expect``;
* ``right``: exit code 0 and the right answer (``check``).

The commands run in-process through :func:`fastervoxelpose.cli.main` (as ``fastervoxelpose ...``)
on the real Pose2Sim trial (4 views, real OpenPose BODY_25B) with a small untrained model and
at most 2 frames. docs/RELIABILITY.md lists the cases with the count per class.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import re
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest
import torch

from conftest import data_path, infer_until_lines_then_sigterm
from fastervoxelpose.core.cameras import Camera, CameraRig
from fastervoxelpose.io.checkpoints import save_checkpoint
from fastervoxelpose.cli import main
from fastervoxelpose.core.config import ModelConfig
from fastervoxelpose.io.results import JsonlWriter, read_jsonl
from fastervoxelpose.io.sources import match_folders
from fastervoxelpose.models import FasterVoxelPose
from fastervoxelpose.rigs.formats import load_rig
from fastervoxelpose.core.skeletons import BODY25, BODY25B

P2S_POSE = ("pose2sim_balancing", "S00_P00_SingleParticipant", "S00_P00_T01_BalancingTrial", "pose")
P2S_CALIB = ("pose2sim_balancing", "S00_Calibration", "Calib_qualisys.toml")
FRAMES = 2


@dataclass
class Env:
    """The files every case draws from (built once)."""

    root: Path
    rig: Path        # the real Pose2Sim TOML
    kp: Path         # the real OpenPose BODY_25B folders (2 frames each)
    model: Path      # a small untrained COCO-17 model

    @property
    def out(self) -> Path:
        return self.root / "out" / "poses.jsonl"

    def infer(self, *extra: str, rig: Path | None = None, kp: Path | None = None, out: str | None = None,
              model: bool = True) -> list[str]:
        args = ["infer", "--rig", str(rig or self.rig), "--out", out or str(self.out), "--no-progress",
                "--threads", "1"] + (["--model", str(self.model)] if model else [])
        if not any(a in extra for a in ("--keypoints", "--heatmaps", "--predictions", "--coco")):
            args += ["--keypoints", str(kp or self.kp), "--skeleton", "body25b"]
        return args + list(extra)

    def path(self, name: str) -> Path:
        return self.root / name


def _copy_frames(src: Path, dst: Path, rename: Callable[[int, int], str], frames: int = FRAMES) -> None:
    for v, folder in enumerate(sorted(src.iterdir())):
        target = dst / folder.name
        target.mkdir(parents=True)
        for i in range(frames):
            shutil.copy(folder / f"cam0{v + 1}.{i:04d}.json", target / rename(v, i))


def _to_body25(doc: dict[str, Any]) -> dict[str, Any]:
    """A BODY_25B OpenPose document written as BODY_25 (neck and mid-hip from the shoulders and hips)."""
    for person in doc["people"]:
        k = np.asarray(person["pose_keypoints_2d"], dtype=float).reshape(25, 3)
        out = np.zeros((25, 3))
        for j, name in enumerate(BODY25.joints):
            if name in BODY25B.joints:
                out[j] = k[BODY25B.index(name)]
        for name, (a, b) in (("neck", ("l_shoulder", "r_shoulder")), ("mid_hip", ("l_hip", "r_hip"))):
            pa, pb = k[BODY25B.index(a)], k[BODY25B.index(b)]
            out[BODY25.index(name)] = [*(pa[:2] + pb[:2]) / 2, min(pa[2], pb[2])]
        person["pose_keypoints_2d"] = out.ravel().tolist()
    return doc


def _rig_json(rig: CameraRig, path: Path, change: Callable[[Camera], Camera] | None = None) -> Path:
    CameraRig(tuple(change(c) if change else c for c in rig)).to_json(path)
    return path


@pytest.fixture(scope="module")
def env(tmp_path_factory) -> Env:
    root = tmp_path_factory.mktemp("bad")
    torch.manual_seed(0)
    model = root / "small.safetensors"
    save_checkpoint(FasterVoxelPose(ModelConfig.shelf(cube_voxels=16, max_people=4)), model)
    src = data_path(*P2S_POSE)
    e = Env(root, data_path(*P2S_CALIB), root / "kp", model)
    _copy_frames(src, e.kp, lambda v, i: f"cam0{v + 1}.{i:04d}.json")
    # folder names: one typo; not named after the cameras at all
    _copy_frames(src, root / "kp_typo", lambda v, i: f"cam0{v + 1}.{i:04d}.json")
    (root / "kp_typo" / "cam04_json").rename(root / "kp_typo" / "cam4_jsno")
    # frame names with a constant number after the frame number; duplicates; two changing numbers
    _copy_frames(src, root / "kp_suffix", lambda v, i: f"frame_{i:04d}_body25.json")
    _copy_frames(src, root / "kp_dup", lambda v, i: f"cam0{v + 1}.{i:04d}.json")
    for folder in (root / "kp_dup").iterdir():
        shutil.copy(next(folder.glob("*.0000.json")), folder / "copy_of_0.json")
    _copy_frames(src, root / "kp_two", lambda v, i: f"take{i + 1}_frame{i:04d}.json")
    # the same detections written as BODY_25
    shutil.copytree(e.kp, root / "kp_body25")
    for f in (root / "kp_body25").rglob("*.json"):
        f.write_text(json.dumps(_to_body25(json.loads(f.read_text()))))
    # a file that breaks at frame 6, after frames 0-5 were written (the skeleton check reads frames 0-4)
    _copy_frames(src, root / "kp_broken", lambda v, i: f"cam0{v + 1}.{i:04d}.json", frames=7)
    (root / "kp_broken" / "cam02_json" / "cam02.0006.json").write_text("{\"people\": [")
    # the same detections as COCO-17 JSON, frames in file names '<camera>/frame_0000_body25.jpg'
    rig = load_rig(e.rig)
    images, anns = [], []
    for v, folder in enumerate(sorted(e.kp.iterdir())):
        for i in range(FRAMES):
            images.append({"id": len(images), "file_name": f"{rig.names[v]}/frame_{i:04d}_body25.jpg"})
            for person in json.loads((folder / f"cam0{v + 1}.{i:04d}.json").read_text())["people"]:
                k = np.asarray(person["pose_keypoints_2d"], dtype=float).reshape(25, 3)[:17]
                anns.append({"image_id": images[-1]["id"], "keypoints": k.ravel().tolist(), "score": 1.0})
    (root / "coco.json").write_text(json.dumps({"images": images, "annotations": anns}))
    images[1]["file_name"] = images[0]["file_name"].replace("frame_0000", "frame_000")  # camera 0 frame 0 twice
    (root / "coco_dup.json").write_text(json.dumps({"images": images, "annotations": anns}))
    # rigs
    _rig_json(CameraRig(rig.cameras[:1]), root / "one_camera.json")
    flip = np.diag([1.0, -1.0, -1.0])  # 180 deg about the camera's x axis: the camera looks the other way
    _rig_json(rig, root / "away.json", lambda c: dataclasses.replace(c, R=flip @ c.R))
    _rig_json(rig, root / "metres.json", lambda c: dataclasses.replace(c, centre=c.centre / 1000))
    _rig_json(rig, root / "swapped.json", lambda c: dataclasses.replace(c, image_size=c.image_size[::-1]))
    text = e.rig.read_text()

    def transpose(m: re.Match) -> str:
        values = [float(v) for v in re.findall(r"-?[\d.e+-]+", m.group(1))]
        K = np.array(values).reshape(3, 3).T
        return "matrix = " + json.dumps(K.tolist())
    (root / "transposed_K.toml").write_text(re.sub(r"matrix = (\[.*\])", transpose, text))
    return e


@dataclass(frozen=True)
class Case:
    """``argv`` runs ``fastervoxelpose ARGV``; ``call`` (instead) runs a library call, whose
    ``ValueError`` is the error. ``setup`` prepares (monkeypatches, earlier runs); ``exit_code``
    is a right answer's exit status (130: interrupted)."""

    name: str
    argv: Callable[[Env], list[str]] | None
    outcome: str                      # "error", "warning" or "right"
    expect: str = ""                  # in the error line / a warning / the interruption line
    check: Callable[[Env, str], None] | None = None  # the right answer (env, stdout)
    setup: Callable[[Env, Any], None] | None = None
    call: Callable[[Env], None] | None = None
    exit_code: int = 0


def frames_of(path: Path) -> list[int]:
    return [d["frame"] for d in read_jsonl(path)]


def out_frames(expected: list[int]) -> Callable[[Env, str], None]:
    def check(e: Env, stdout: str) -> None:
        assert frames_of(e.root / "out" / "poses.jsonl") == expected
    return check


def voxels_printed(expected: str) -> Callable[[Env, str], None]:
    def check(e: Env, stdout: str) -> None:
        assert expected in stdout, stdout
    return check


def first_frame_ids_null(e: Env, stdout: str) -> None:
    docs = read_jsonl(e.root / "out" / "poses.jsonl")
    assert docs[0]["people"] and all(p["id"] is None for p in docs[0]["people"])  # min hits 3, not the config's 1


def _write(e: Env, name: str, content: str | bytes) -> str:
    p = e.path(name)
    p.write_bytes(content if isinstance(content, bytes) else content.encode())
    return str(p)


def _npz(e: Env, name: str, scale: float = 1.0, nan: bool = False, frames: list[int] | None = None) -> str:
    rng = np.random.default_rng(0)
    hm = (rng.random((2, 4, 17, 152, 200)) * scale).astype(np.float32)
    if nan:
        hm[1, 2, 3, 4, 5] = np.nan
    extra = {} if frames is None else {"frames": np.array(frames)}
    p = e.path(name)
    np.savez(p, heatmaps=hm, image_size=np.array([1088, 1920]), image_to_heatmap=np.array([[0.1, 0, 0], [0, 0.08, 0]]),
             **extra)
    return str(p)


def _nan_model(e: Env) -> str:
    model = FasterVoxelPose(ModelConfig.shelf(cube_voxels=16, max_people=4))
    with torch.no_grad():
        next(model.parameters()).view(-1)[0] = float("nan")
    p = e.path("nan.safetensors")
    save_checkpoint(model, p)
    return str(p)


def _onnx_folder(e: Env) -> str:
    folder = e.path("bad_onnx")
    folder.mkdir(exist_ok=True)
    from fastervoxelpose.runtime.loading import ONNX_FILES, load_model
    model, _ = load_model(str(e.model))
    (folder / "config.json").write_text(json.dumps(model.config.to_dict()))
    for name in ONNX_FILES[1:]:
        (folder / name).write_bytes(b"not an onnx model")
    return str(folder)


def _config(e: Env, name: str, text: str) -> str:
    return _write(e, name, text)


def _training_config(e: Env) -> str:
    from test_training import write_config  # the tiny synthetic training config of the training tests
    folder = e.path("train_cfg")
    folder.mkdir(exist_ok=True)
    return str(write_config(folder, run={"steps": 1, "checkpoint_every": 1}))


CASES: list[Case] = [
    # 1. camera folders
    Case("folder name typo", lambda e: e.infer(kp=e.path("kp_typo")), "error",
         "cameras ['cam_04'] have no sub-folder named after them"),
    # 2. the skeleton
    Case("--skeleton body25 on BODY_25B data", lambda e: e.infer("--skeleton", "body25"), "error",
         "pass --skeleton body25b"),
    Case("--skeleton body25 on BODY_25 data", lambda e: e.infer("--skeleton", "body25", kp=e.path("kp_body25")),
         "right", check=out_frames([0, 1])),
    # 3. the rig
    Case("1-camera rig", lambda e: e.infer(rig=e.path("one_camera.json"), kp=e.path("kp_one")), "error",
         "at least 2 views"),
    Case("cameras facing away", lambda e: e.infer(rig=e.path("away.json")), "error",
         "every camera faces away from the capture space"),
    Case("camera centres in metres", lambda e: e.infer(rig=e.path("metres.json")), "error",
         "the centres look like metres"),
    Case("wrong image size", lambda e: e.infer("--image-size", "640", "480"), "error",
         "principal point (533, 948) lies outside its 640 x 480 image"),
    Case("width and height swapped", lambda e: e.infer(rig=e.path("swapped.json")), "error",
         "the image size looks swapped"),
    Case("transposed K (MATLAB)", lambda e: e.infer(rig=e.path("transposed_K.toml")), "error", "K: looks transposed"),
    Case("calib check: a rig in metres is a unit mistake",
         lambda e: ["calib", "check", "--rig", str(e.path("metres.json"))], "right", exit_code=1,
         check=lambda e, out: (assert_in("ERROR: the cameras are within", out), assert_not_in("faces away", out))),
    Case("calib check: width and height swapped", lambda e: ["calib", "check", "--rig", str(e.path("swapped.json"))],
         "right", exit_code=1, check=lambda e, out: assert_in("ERROR: camera cam_01: the image size looks swapped", out)),
    # 4. frame numbers
    Case("frame_0000_body25.json names", lambda e: e.infer(kp=e.path("kp_suffix")), "right",
         check=out_frames([0, 1])),
    Case("COCO file names frame_0000_body25.jpg", lambda e: e.infer("--coco", str(e.path("coco.json")),
                                                                  "--skeleton", "coco17"),
         "right", check=out_frames([0, 1])),
    Case("COCO: two images of one camera and frame", lambda e: e.infer("--coco", str(e.path("coco_dup.json")),
                                                                       "--skeleton", "coco17"),
         "error", "'frame_0000_body25.jpg' and 'frame_000_body25.jpg' both have frame number"),
    Case("two files, one frame number", lambda e: e.infer(kp=e.path("kp_dup")), "error", "both have frame number 0"),
    Case("two numbers change", lambda e: e.infer(kp=e.path("kp_two")), "error", "--frame-pattern"),
    Case("--frame-pattern picks the number", lambda e: e.infer("--frame-pattern", r"take(\d+)", kp=e.path("kp_two")),
         "right", check=out_frames([1, 2])),
    Case("--frame-pattern without a group", lambda e: e.infer("--frame-pattern", r"\d+"), "error",
         "exactly one capture group"),
    Case("--frame-pattern matching no name", lambda e: e.infer("--frame-pattern", r"video_(\d+)"), "error",
         "does not match the file name"),
    # 5. outputs
    Case("--out is the --rig file", lambda e: e.infer(out=str(e.path("rig_copy.toml")), rig=e.path("rig_copy.toml")),
         "error", "is the input of --rig"),
    Case("--out inside --keypoints", lambda e: e.infer(out=str(e.kp / "cam01_json" / "cam01.0000.json")), "error",
         "lies inside the input folder of --keypoints"),
    Case("--npz is --out", lambda e: e.infer("--npz", str(e.root / "out" / "poses.jsonl")), "error",
         "is also --out"),
    # 7. numeric options
    Case("--max-frames -2", lambda e: e.infer("--max-frames", "-2"), "error", "--max-frames: expected a whole number >= 1"),
    Case("--sigma -3", lambda e: e.infer("--sigma", "-3"), "error", "--sigma: expected a finite number in (0, 50]"),
    Case("--sigma 0", lambda e: e.infer("--sigma", "0"), "error", "--sigma: expected"),
    Case("--sigma 2000", lambda e: e.infer("--sigma", "2000"), "error", "--sigma: expected"),
    Case("--min-score nan", lambda e: e.infer("--min-score", "nan"), "error", "--min-score: expected a finite number"),
    Case("--threads -1", lambda e: e.infer("--threads", "-1"), "error", "--threads: expected a whole number >= 1"),
    Case("--space-size in metres", lambda e: e.infer("--space-size", "8", "8", "2"), "error", "(metres? multiply by 1000)"),
    Case("--space-size keeps the voxel size", lambda e: e.infer("--space-size", "6000", "6000", "2000"), "right",
         check=voxels_printed("(60, 60, 20) voxels (102 x 102 x 105 mm)")),
    # 8. --config against the command line
    Case("an explicit default beats --config",
         lambda e: e.infer("--config", _config(e, "hits.yaml", "track-min-hits: 1\nmin-score: -1\n"),
                           "--track-min-hits", "3", "--refine", "none"), "right", check=first_frame_ids_null),
    # 9. no tracebacks
    Case("--out is a folder", lambda e: e.infer(out=str(e.root)), "error", "is a folder; expected a file path"),
    Case("--out not writable", lambda e: e.infer(out="/sys/fastervoxelpose-test.jsonl"), "error",
         "--out: /sys/fastervoxelpose-test.jsonl: cannot write next to it"),
    Case("--out under a file", lambda e: e.infer(out=str(e.rig) + "/poses.jsonl"), "error", "is a file, not a folder"),
    Case("empty npz", lambda e: e.infer("--heatmaps", _write(e, "empty.npz", b"")), "error", "it is not readable as one"),
    Case("truncated npz", lambda e: e.infer("--heatmaps", _write(e, "cut.npz", Path(_npz(e, "full.npz")).read_bytes()[:5000])),
         "error", "it is not readable as one"),
    Case(".npy for --heatmaps", lambda e: e.infer("--heatmaps", str(_npy(e))), "error", "(an .npy file)"),
    Case("--predictions not a pickle", lambda e: e.infer("--predictions", _write(e, "p.pkl", "hello")), "error",
         "not readable as a pickle"),
    Case("corrupt .onnx", lambda e: e.infer("--backend", "onnx", "--onnx", _onnx_folder(e), model=False), "error",
         "not a readable ONNX model"),
    Case("--device cuda without a GPU", lambda e: e.infer("--device", "cuda"), "error", "--device: cuda needs a CUDA GPU"),
    Case("broken YAML", lambda e: e.infer("--config", _config(e, "broken.yaml", "sigma: [1, 2\nrig: x\n")), "error",
         "not valid YAML at line"),
    Case("full disk", lambda e: e.infer(out="/dev/full"), "error",
         "--out/--npz: writing failed after 0 frames: No space left on device (/dev/full)"),
    # 10. quiet nonsense
    Case("heatmaps 0-255", lambda e: e.infer("--heatmaps", _npz(e, "hm255.npz", 255.0)), "error", "divide by 255"),
    Case("heatmaps slightly above 1", lambda e: e.infer("--heatmaps", _npz(e, "hm11.npz", 1.1), "--max-frames", "1"),
         "warning", "are clamped to it"),
    Case("NaN weights", lambda e: e.infer("--model", _nan_model(e)), "error", "NaN or inf values"),
    Case("eval --scenes 0", lambda e: ["eval", "--model", str(e.model), "--scenes", "0"], "error",
         "--scenes: expected"),
    # found while building the suite
    Case("--first after --last", lambda e: e.infer("--first", "5", "--last", "2"), "error", "first <= last"),
    Case("--keypoint-min-score 2", lambda e: e.infer("--keypoint-min-score", "2"), "error", "--keypoint-min-score"),
    Case("--track-min-hits 0", lambda e: e.infer("--track-min-hits", "0"), "error", "--track-min-hits"),
    Case("--image-size 0 0", lambda e: e.infer("--image-size", "0", "0"), "error", "--image-size"),
    Case("--pictures is a file", lambda e: e.infer("--pictures", str(e.rig)), "error", "is a file; expected a folder"),
    Case("--config value of the wrong type", lambda e: e.infer("--config", _config(e, "t.yaml", "sigma: abc\n")),
         "error", "t.yaml: sigma: expected float"),
    Case("--config list of the wrong length", lambda e: e.infer("--config", _config(e, "l.yaml", "space-center: [1, 2]\n")),
         "error", "expected a list of 3 values"),
    Case("--config not a mapping", lambda e: e.infer("--config", _config(e, "m.yaml", "- a\n- b\n")), "error",
         "expected a mapping"),
    Case("heatmaps with NaN", lambda e: e.infer("--heatmaps", _npz(e, "hmnan.npz", nan=True)), "error",
         "NaN or inf"),
    Case("npz frames repeat", lambda e: e.infer("--heatmaps", _npz(e, "hmdup.npz", frames=[3, 3])), "error",
         "frame numbers repeat"),
    Case("--first after the last frame", lambda e: e.infer("--first", "50"), "error", "no frames to process"),
    Case("--out with a trailing slash", lambda e: e.infer(out=str(e.root / "newdir") + "/"), "error",
         "is a folder; expected a file path"),
    Case("--resume onto a file that is not JSONL", lambda e: e.infer("--resume", out=_write(e, "bin.jsonl", b"\x00\xff\n")),
         "error", "is not a poses JSONL written by infer"),
    Case("--config with an unknown option", lambda e: e.infer("--config", _config(e, "u.yaml", "sigmaa: 3\n")), "error",
         "unknown option 'sigmaa'"),
    Case("--config that does not exist", lambda e: e.infer("--config", str(e.path("nope.yaml"))), "error",
         "nope.yaml does not exist"),
    Case("NaN keypoint coordinates are missing joints", lambda e: e.infer(kp=_nan_keypoints(e)), "right",
         check=out_frames([0, 1])),
    Case("an empty camera folder", lambda e: e.infer(kp=_empty_camera(e)), "error", "holds no .json files"),
    Case("keypoints outside the images", lambda e: e.infer("--image-size", "1000", "1100"), "warning",
         "lie outside the rig's images"),
    Case("--resume with another model's output", lambda e: e.infer("--resume", out=_foreign_jsonl(e)), "error",
         "expected people of coco17 with 17 joints"),
    Case("onnx folder in the working directory: 'export onnx' is still the sub-command",
         lambda e: ["export", "onnx", "--out", str(e.path("exp"))], "error", "export onnx: --model NAME"),
    # cases that need a setup or a library call
    Case("10 cameras: view2 before view10", None, "right", call=lambda e: _ten_views(e)),
    Case("a run that fails keeps the old --out", lambda e: e.infer("--max-frames", "7", kp=e.path("kp_broken")),
         "error", "not valid JSON (Expecting value: line 1 column 13 (char 12)) (at frame 7; ", setup=lambda e, mp: e.out.write_text("precious\n")),
    Case("Ctrl-C: valid JSONL and npz up to the last frame, exit 130", lambda e: e.infer("--npz", str(e.path("out/p.npz"))),
         "right", "interrupted after 1 of 2 frames", check=lambda e, out: _interrupted_outputs(e),
         setup=lambda e, mp: _interrupt_after(mp, 1), exit_code=130),
    Case("--resume continues an interrupted run", lambda e: e.infer("--resume", "--min-score", "-1"), "right",
         setup=lambda e, mp: _interrupted_run(e, mp), check=lambda e, out: _same_as_straight(e)),
    Case("--resume after a SIGKILL continues from the temporary file", lambda e: e.infer("--resume", "--min-score", "-1"),
         "right", setup=lambda e, mp: _killed_run(e), check=lambda e, out: (_same_as_straight(e), _no_partials(e))),
    Case("a killed run's temporary file is reported", lambda e: e.infer("--min-score", "-1"), "warning",
         "left by an infer run that was killed; --resume continues", setup=lambda e, mp: _killed_run(e)),
    Case("train into an existing --output without --resume", lambda e: _train_argv(e), "error",
         "already holds a training run", setup=lambda e, mp: _train_once(e)),
    Case("--resume follows latest.json", None, "right", call=lambda e: _latest_json(e)),
    Case("a full disk: the write's error, not the truncate's", None, "error", "No space left on device",
         call=lambda e: _write_to_dev_full()),
    Case("a real SIGTERM: valid JSONL and npz, one line, exit 143", None, "right", call=lambda e: _real_sigterm(e)),
]


def _real_sigterm(e: Env) -> None:
    """``infer`` in a child process, SIGTERM once 2 frames are in its temporary output."""
    out = e.path("out/term.jsonl")
    argv = e.infer("--npz", str(e.path("out/term.npz")), "--max-frames", "40", out=str(out),
                   kp=data_path(*P2S_POSE))
    returncode, err = infer_until_lines_then_sigterm(argv, out)
    assert returncode == 143, err
    lines = [line for line in err.splitlines() if line.strip() and "rig check" not in line]
    assert len(lines) == 1 and "interrupted after" in lines[0] and "--resume" in lines[0], err
    frames = frames_of(out)
    assert len(frames) >= 2 and out.read_text().endswith("\n")
    with np.load(e.path("out/term.npz")) as z:
        assert z["frames"].tolist() == frames
    assert not list(out.parent.glob(".*partial*"))


def _ten_views(e: Env) -> None:
    rig = load_rig(e.rig)
    cams = tuple(dataclasses.replace(rig[i % 4], name=f"c{i}") for i in range(10))
    root = e.path("ten")
    for i in range(10):
        (root / f"view{i + 1}").mkdir(parents=True, exist_ok=True)
    order = [p.name for p in match_folders(root, CameraRig(cams))]
    assert order == [f"view{i + 1}" for i in range(10)], order


def _interrupt_after(monkeypatch: Any, frames: int) -> None:
    """Ctrl-C arrives while frame ``frames`` is being read (as a KeyboardInterrupt would)."""
    import fastervoxelpose.cli.infer as infer_cli

    real = infer_cli.run_inference

    def interrupted(model, rig, source, *args, **kwargs):
        def gen():
            for i, item in enumerate(source):
                if i == frames:
                    raise KeyboardInterrupt
                yield item
        return real(model, rig, gen(), *args, **kwargs)
    monkeypatch.setattr(infer_cli, "run_inference", interrupted)


def _interrupted_outputs(e: Env) -> None:
    assert frames_of(e.out) == [0] and e.out.read_text().endswith("\n")
    with np.load(e.path("out/p.npz")) as z:
        assert z["frames"].tolist() == [0] and z["poses"].shape[0] == 1
    assert not [p for p in e.out.parent.iterdir() if "partial" in p.name]


def _interrupted_run(e: Env, monkeypatch: Any) -> None:
    with monkeypatch.context() as mp:
        _interrupt_after(mp, 1)
        assert main(e.infer("--min-score", "-1")) == 130
    assert frames_of(e.out) == [0]


def _killed_run(e: Env) -> None:
    """What a SIGKILL after frame 0 leaves: the temporary file of a process that is gone, with
    frame 0 and the torn start of frame 1."""
    import subprocess
    import sys

    first = e.path("out/first.jsonl")
    assert main(e.infer("--min-score", "-1", "--max-frames", "1", out=str(first))) == 0
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    partial = e.out.parent / f".{e.out.name}.partial-{int(dead.stdout)}"
    partial.write_text(first.read_text() + '{"frame":1,"peo')
    first.unlink()


def _no_partials(e: Env) -> None:
    assert not list(e.out.parent.glob(".*partial*"))


def _same_as_straight(e: Env) -> None:
    straight = e.path("out/straight.jsonl")
    assert main(e.infer("--min-score", "-1", out=str(straight))) == 0
    assert read_jsonl(e.out) == read_jsonl(straight)  # same frames, joints and ids


def _train_argv(e: Env) -> list[str]:
    return ["train", "--config", _training_config(e), "--output", str(e.path("run"))]


def _train_once(e: Env) -> None:
    """A run folder as training leaves it (its logs; checkpoints are tested in test_training)."""
    e.path("run").mkdir(exist_ok=True)
    (e.path("run") / "train.csv").write_text("step,loss\n0,1.0\n")


def _latest_json(e: Env) -> None:
    from fastervoxelpose.training.checkpointing import latest_checkpoint
    root = e.path("ckpt") / "checkpoints"
    for step in (2, 4):
        (root / f"step-{step:08d}").mkdir(parents=True, exist_ok=True)
        (root / f"step-{step:08d}" / "meta.json").write_text("{}")
    (root / "latest.json").write_text(json.dumps({"step": 2, "path": "step-00000002"}))
    assert latest_checkpoint(root.parent).name == "step-00000002"


def _write_to_dev_full() -> None:
    with JsonlWriter("/dev/full") as w:
        try:
            w.write({"frame": 0, "people": []})
        except OSError as exc:
            raise ValueError(str(exc)) from None


def assert_in(text: str, out: str) -> None:
    assert text in out, out


def assert_not_in(text: str, out: str) -> None:
    assert text not in out, out


def _npy(e: Env) -> Path:
    p = e.path("hm.npy")
    np.save(p, np.zeros((2, 4, 17, 8, 8), dtype=np.float32))
    return p


def _empty_camera(e: Env) -> Path:
    root = e.path("kp_empty")
    if not root.exists():
        shutil.copytree(e.kp, root)
        for f in (root / "cam03_json").iterdir():
            f.unlink()
    return root


def _nan_keypoints(e: Env) -> Path:
    """The nose of a person with NaN pixels and score 0.9 (Python's JSON reads and writes NaN)."""
    root = e.path("kp_nan")
    if not root.exists():
        shutil.copytree(e.kp, root)
        f = root / "cam01_json" / "cam01.0000.json"
        doc = json.loads(f.read_text())
        doc["people"][0]["pose_keypoints_2d"][:3] = [float("nan"), float("nan"), 0.9]
        f.write_text(json.dumps(doc))
    return root


def _foreign_jsonl(e: Env) -> str:
    p = e.path("foreign.jsonl")
    p.write_text(json.dumps({"frame": 0, "people": [{"id": 0, "score": 0.9, "skeleton": "panoptic15",
                                                     "joints": [[0, 0, 0]] * 15}]}) + "\n")
    return str(p)


@pytest.fixture
def prepared(env: Env, monkeypatch, tmp_path) -> Env:
    """Per case: an empty output folder, the rig copy some cases use, a working directory with a
    folder named onnx (it used to shadow the 'onnx' sub-command)."""
    out = env.root / "out"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir()
    shutil.copy(env.rig, env.path("rig_copy.toml"))
    kp_one = env.path("kp_one")
    if not kp_one.exists():
        (kp_one / "cam01_json").mkdir(parents=True)
        for f in (env.kp / "cam01_json").iterdir():
            shutil.copy(f, kp_one / "cam01_json" / f.name)
    (tmp_path / "onnx").mkdir()
    monkeypatch.chdir(tmp_path)
    return env


def _snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_bad_input(case: Case, prepared: Env, capsys, caplog, monkeypatch) -> None:
    if "onnx" in case.name:
        pytest.importorskip("onnxruntime")
    if case.setup is not None:
        case.setup(prepared, monkeypatch)
    argv = case.argv(prepared) if case.argv is not None else None
    capsys.readouterr()
    before = _snapshot(prepared.root)
    with caplog.at_level(logging.WARNING):
        if case.call is not None:
            try:
                case.call(prepared)
                rc = 0
            except ValueError as exc:
                print(f"fastervoxelpose call: error: {exc}", file=__import__("sys").stderr)
                rc = 2
            argv = ["call"]
        else:
            assert argv is not None
            rc = main(argv)
    out, err = capsys.readouterr()
    warnings = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert "Traceback" not in err
    if case.outcome == "error":
        assert rc == 2, (rc, out, err)
        lines = [line for line in err.splitlines() if line.strip()]
        assert len(lines) == 1 and lines[0].startswith(f"fastervoxelpose {argv[0]}: error: "), err
        print(f"[{case.name}] {lines[0]}")
        assert case.expect in lines[0], lines[0]
        assert _snapshot(prepared.root) == before, "an error changed or created files"  # nothing written
    elif case.outcome == "warning":
        assert rc == 0, (rc, err)
        assert any(case.expect in w for w in warnings), warnings
    else:
        assert case.outcome == "right"
        assert rc == case.exit_code, (rc, err)
        if case.exit_code in (130, 143):  # interrupted: one line
            lines = [line for line in err.splitlines() if line.strip()]
            assert len(lines) == 1 and case.expect in lines[0], err
        if case.check is not None:
            case.check(prepared, out)


def test_the_table_has_every_class() -> None:
    counts = {k: sum(c.outcome == k for c in CASES) for k in ("error", "warning", "right")}
    assert sum(counts.values()) == len(CASES) and all(counts.values()), counts
    assert len({c.name for c in CASES}) == len(CASES)


def test_reliability_doc_lists_the_suite() -> None:
    """docs/RELIABILITY.md gives the count per class of this table."""
    text = (Path(__file__).resolve().parents[2] / "docs" / "RELIABILITY.md").read_text()
    counts = {k: sum(c.outcome == k for c in CASES) for k in ("error", "warning", "right")}
    assert f"one table of {len(CASES)} cases" in text
    for label, key in (("error", "error"), ("warning", "warning"), ("right answer", "right")):
        assert f"**{label}** ({counts[key]})" in text, (label, counts[key])
