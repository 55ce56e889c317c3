"""The training loop: HDN and JLN trained jointly (docs/METHOD.md §6.3).

Two Adam optimizers, one over the detection networks (bird's-eye + height: HDN) and one over
the joint networks (plane + weight: JLN); the joint network always sees detached proposals, so
the two losses train disjoint parameters. Differences from the reference schedule, each a
config option (``optim``): an optional linear warm-up + cosine learning-rate schedule, a first
phase where the joint network trains on ground-truth proposals (so that it learns while the
detector is still random), and the HDN loss stepped every iteration (``hdn_accumulation: 1``)
instead of the reference's accumulation over 4 batches that drops every 4th (``4`` reproduces it).

Determinism: the weights are drawn after ``torch.manual_seed(seed)``; sample ``i`` is a pure
function of the seed and ``i``; the learning rate is a function of the step; so a run resumed
from its checkpoint at step ``s`` computes bit-identical weights to an uninterrupted run (same
device, threads and precision).

Distributed data parallel: started by ``torchrun --nproc_per_node=N`` (the ``RANK`` /
``WORLD_SIZE`` / ``LOCAL_RANK`` / ``MASTER_ADDR`` environment), the trainer joins the process
group (``gloo`` on the CPU, ``nccl`` on CUDA, rank ``r`` on ``cuda:LOCAL_RANK``) and wraps the
model in ``DistributedDataParallel``. ``run.batch_size`` stays the global batch: step ``s``
trains on samples ``[s B, (s + 1) B)`` as in one process, rank ``r`` taking the ``r``-th slice
of ``B / N``; gradients are averaged across ranks. Only rank 0 writes checkpoints, logs and the
final weights; every rank resumes from rank 0's newest checkpoint. The per-rank loss means
(over each rank's people) and per-rank BatchNorm statistics are the two differences from one
process; with ``optim.freeze_batchnorm`` and the same number of people per rank the runs are
equal up to floating-point summation order (``tests/training/test_distributed.py``).
"""

from __future__ import annotations

import csv
import dataclasses
import logging
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import torch

from ..core.config import ModelConfig
from ..core.cpu import has_native_bf16
from ..evaluation.heldout import batches, evaluate_samples
from ..io.checkpoints import save_checkpoint
from ..models import FasterVoxelPose, PoseTargets
from .checkpointing import latest_checkpoint, list_checkpoints, load_training_checkpoint, save_training_checkpoint
from .config import TrainingConfig, build_loss_config, build_model_config
from .data import build_datasets, collate

__all__ = ["Trainer", "TrainResult", "Distributed", "distributed_from_env", "rank_indices", "joint_subset",
           "enable_bf16_training", "learning_rate", "HDN_LOSSES", "JLN_LOSSES"]

log = logging.getLogger(__name__)

HDN_LOSSES = ("heatmap_2d", "box", "offset", "heatmap_1d")
JLN_LOSSES = ("plane", "fused", "distill")
#: ``elapsed_s``: the loop's wall clock (validation excluded); ``cpu_s``: this process's CPU seconds over
#: the same steps (all its threads; loader workers not included): the compute spent, which on a shared
#: machine is what a core-hour means.
TRAIN_COLUMNS = ["step", "elapsed_s", "lr", "proposals", *HDN_LOSSES, *JLN_LOSSES, "total", "samples_per_s", "cpu_s"]
VAL_COLUMNS = ["step", "elapsed_s", "val_joint_l1_mm", "mpjpe@500", "ap@25", "ap@50", "ap@100", "recall@500",
               "pcp3d", "hdn_root_error", "hdn_precision", "hdn_recall", "hdn_box_iou"]


def learning_rate(step: int, cfg: TrainingConfig) -> float:
    """The learning rate of ``step`` (0-based)."""
    o, total = cfg.optim, cfg.run.steps
    if o.warmup_steps and step < o.warmup_steps:
        return o.lr * (step + 1) / o.warmup_steps
    if o.schedule == "constant":
        return o.lr
    span = max(total - o.warmup_steps, 1)
    t = min(max(step - o.warmup_steps, 0) / span, 1.0)
    return o.lr * (o.min_lr_ratio + (1 - o.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * t)))


@dataclass(frozen=True)
class Distributed:
    """This process's place in a distributed run."""

    rank: int
    world_size: int
    local_rank: int

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def distributed_from_env() -> Distributed | None:
    """The torchrun environment (``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``), or None for one process."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return None
    try:
        rank, local = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", os.environ["RANK"]))
    except (KeyError, ValueError) as exc:
        raise ValueError(f"WORLD_SIZE={world} but RANK / LOCAL_RANK are missing or not integers ({exc}); "
                         "start distributed runs with torchrun") from exc
    if not 0 <= rank < world:
        raise ValueError(f"RANK: expected 0 <= RANK < WORLD_SIZE={world}, got {rank}")
    return Distributed(rank, world, local)


def rank_indices(start_step: int, stop_step: int, batch_size: int, rank: int = 0, world_size: int = 1) -> list[int]:
    """The sample indices rank ``rank`` trains on in steps ``[start_step, stop_step)``: its
    slice of ``batch_size / world_size`` of each step's global batch ``[s B, (s + 1) B)``."""
    if batch_size % world_size:
        raise ValueError(f"run.batch_size: the global batch ({batch_size}) must be divisible by the number of "
                         f"processes ({world_size})")
    local = batch_size // world_size
    return [s * batch_size + rank * local + i for s in range(start_step, stop_step) for i in range(local)]


class _Indices(torch.utils.data.Sampler):
    def __init__(self, indices: list[int]) -> None:
        self.indices = indices

    def __iter__(self) -> Iterator[int]:
        return iter(self.indices)

    def __len__(self) -> int:
        return len(self.indices)


def joint_subset(num_people: torch.Tensor, slots: int, index: torch.Tensor, seed: int, people: int) -> torch.Tensor:
    """``(B, slots)`` bool: for each sample, ``min(num_people, people)`` of its people drawn
    without replacement, a function of ``(seed, sample index)`` alone (so resumed and
    distributed runs draw the same people)."""
    mask = torch.zeros((len(num_people), slots), dtype=torch.bool)
    for b, (n, i) in enumerate(zip(num_people.tolist(), index.tolist())):
        chosen = np.random.default_rng([seed, 0x10C, int(i)]).permutation(int(n))[:people]
        mask[b, torch.as_tensor(chosen, dtype=torch.long)] = True
    return mask


def enable_bf16_training(model: FasterVoxelPose) -> None:
    """Channels-last weights and bfloat16 autocast around the two 2D networks (bird's-eye and
    plane network) in training mode, outputs returned in float32. The 1D height network, the
    weight network, the soft-argmax, the fusion and all geometry stay in float32 (world mm in
    bf16 would lose ~30 mm). Wraps the instances' ``forward`` (the state dict is unchanged)."""
    model.to(memory_format=torch.channels_last)
    for net in (model.birds_eye, model.plane_net):
        if getattr(net, "_bf16_wrapped", False):
            continue
        inner = net.forward

        def forward(x: torch.Tensor, _inner: Any = inner) -> Any:
            x = x.contiguous(memory_format=torch.channels_last)
            with torch.autocast(device_type=x.device.type, dtype=torch.bfloat16):
                out = _inner(x)
            if isinstance(out, tuple):
                return type(out)(*[None if t is None else t.float() for t in out])  # type: ignore[arg-type]
            return out.float()

        net.forward = forward  # type: ignore[method-assign,assignment]
        setattr(net, "_bf16_wrapped", True)


def _worker_init(_: int) -> None:
    torch.set_num_threads(1)


@dataclass
class TrainResult:
    steps: int
    elapsed_s: float
    final_path: Path
    last_losses: dict[str, float]
    validation: list[dict[str, float]]


def refuse_existing_run(out: str | Path) -> None:
    """A fresh run into a folder that holds another run's checkpoints or logs would mix the two.

    Raises:
        ValueError: ``out`` holds complete checkpoints, ``train.csv`` or ``val.csv``.
    """
    out = Path(out)
    found = list_checkpoints(out)
    logs = [name for name in ("train.csv", "val.csv") if (out / name).exists()]
    if found or logs:
        what = f"checkpoints up to step {found[-1][0]}" if found else " and ".join(logs)
        raise ValueError(f"run.output_dir (--output): {out} already holds a training run ({what}): pass --resume to "
                         "continue it, or choose another --output")


class Trainer:
    """Builds the model, data and optimizers of a :class:`TrainingConfig`; :meth:`train` runs it."""

    def __init__(self, cfg: TrainingConfig) -> None:
        self.cfg = cfg
        r = cfg.run
        if r.threads:
            torch.set_num_threads(r.threads)
        self.device = torch.device("cuda" if (r.device == "cuda" or (r.device == "auto" and torch.cuda.is_available()))
                                   else "cpu")
        if self.device.type == "cuda" and not torch.cuda.is_available():
            raise ValueError("run.device: 'cuda' requested but no CUDA device is available")
        if r.keep_freed_memory and self.device.type == "cpu":
            from ..core.allocator import keep_freed_memory
            keep_freed_memory()
        self.dist = distributed_from_env()
        if self.dist is not None:
            rank_indices(0, 0, r.batch_size, 0, self.dist.world_size)  # checks the divisibility
            import torch.distributed as tdist
            if self.device.type == "cuda":
                self.device = torch.device("cuda", self.dist.local_rank)
                torch.cuda.set_device(self.device)
            if not tdist.is_initialized():
                tdist.init_process_group("nccl" if self.device.type == "cuda" else "gloo")
            log.info("distributed: rank %d of %d (%s, %s)", self.dist.rank, self.dist.world_size,
                     tdist.get_backend(), self.device)
        self.bf16 = r.precision == "bf16" or (r.precision == "auto" and (self.device.type == "cuda" or has_native_bf16()))
        self.model_config: ModelConfig = build_model_config(cfg.model)
        if self.model_config.skeleton and cfg.data.source == "synthetic" and cfg.data.poses == "standing" \
                and self.model_config.num_joints != 17:
            raise ValueError("data.poses: 'standing' gives COCO-17 people; the model needs 17 joints")
        val_len = r.val_scenes if r.val_every else 0
        self.train_set, self.val_set, self.rig = build_datasets(cfg.data, self.model_config, cfg.seed,
                                                                r.steps * r.batch_size, r.val_seed, val_len,
                                                                group=r.batch_size)
        torch.manual_seed(cfg.seed)
        self.model = FasterVoxelPose(self.model_config).to(self.device)
        self._init_record: dict[str, Any] | None = None
        self._detector_record: dict[str, Any] | None = None
        if cfg.model.init:
            self._init_weights(cfg.model.init)
        if cfg.model.detector_init:
            self._init_detector(cfg.model.detector_init)
        self._setup_key: tuple[int, int] | None = None
        if self.bf16:
            enable_bf16_training(self.model)
        self._train_mode()
        self.net: torch.nn.Module = self.model  # what the step calls: the model, or its DDP wrapper
        if self.dist is not None:
            self.net = torch.nn.parallel.DistributedDataParallel(
                self.model, device_ids=[self.device.index] if self.device.type == "cuda" else None)
        m = self.model
        if not cfg.optim.train_detector:
            for p in (p for mod in (m.birds_eye, m.height) for p in mod.parameters()):
                p.requires_grad_(False)
        hdn = [p for mod in (m.birds_eye, m.height) for p in mod.parameters()]
        jln = [p for mod in (m.plane_net, m.weight_net) for p in mod.parameters()]
        self.optimizers = {"hdn": torch.optim.Adam(hdn, lr=cfg.optim.lr), "jln": torch.optim.Adam(jln, lr=cfg.optim.lr)}
        # The losses of each proposal mode (optim.ground_truth_proposal_steps switches them).
        self.loss_config = build_loss_config(cfg)
        self._losses = {mode: dataclasses.replace(self.loss_config, train_proposals=mode)
                        for mode in ("matched", "ground_truth")}
        self.teacher = self._load_teacher(cfg.model.teacher) if cfg.model.teacher else None
        if (self.teacher is None) != (self.loss_config.loss_weights.distill == 0):
            raise ValueError(f"loss.loss_weights.distill: expected > 0 with model.teacher and 0 without, got "
                             f"{self.loss_config.loss_weights.distill} with model.teacher {cfg.model.teacher!r}")
        self.out = cfg.output_dir
        self._cpu_s = 0.0  # CPU seconds of the training steps (TRAIN_COLUMNS)

    def _load_teacher(self, source: str) -> torch.nn.Module:
        """``model.teacher``: the plane network of a shipped model or checkpoint, frozen."""
        from ..runtime.loading import load_model

        teacher, _ = load_model(source)
        mine, theirs = self.model_config, teacher.config
        for name in ("num_joints", "cube_voxels", "cube_size_mm", "beta"):
            if getattr(theirs, name) != getattr(mine, name):
                raise ValueError(f"model.teacher: {source} has {name} {getattr(theirs, name)}, this model "
                                 f"{getattr(mine, name)} (a teacher must see the same planes)")
        plane_net = teacher.plane_net.to(self.device).eval()
        plane_net.requires_grad_(False)
        log.info("model.teacher: the plane network of %s (width %d) teaches this one's (width %d)", source,
                 theirs.joint_width, mine.joint_width)
        return plane_net

    def _source_weights(self, source: str, option: str) -> tuple[FasterVoxelPose, dict[str, torch.Tensor],
                                                                 dict[str, Any] | None]:
        """The model at ``source`` (a shipped name or a checkpoint path), its state dict (with zero
        coverage channels added where this model has that input and it has not) and the record of
        these weights as they are now (a shipped name may later name other weights)."""
        from ..io.checkpoints import load_checkpoint, with_coverage_input
        from ..runtime.zoo import MODELS, lineage, load_model

        model = load_model(source) if source in MODELS else load_checkpoint(source)
        state = model.state_dict()
        if self.model_config.coverage_input and not model.config.coverage_input:
            state = with_coverage_input(state, self.model_config)
            log.info("%s: the coverage channels of %s start at zero weight", option, source)
        return model, state, lineage(source)

    def _init_weights(self, source: str) -> None:
        """``model.init``: a shipped model name or a checkpoint path; the shapes must match, except
        that weights without coverage input start a model with it (:func:`with_coverage_input`) and
        weights of wider networks start narrower ones (:func:`narrowed_state_dict`)."""
        from ..io.checkpoints import narrowed_state_dict

        init, theirs, self._init_record = self._source_weights(source, "model.init")
        mine = self.model.state_dict()
        widths = ("detector_width", "joint_width", "weight_width")
        if any(getattr(init.config, w) > getattr(self.model_config, w) for w in widths) and \
                all(getattr(init.config, w) >= getattr(self.model_config, w) for w in widths):
            theirs = narrowed_state_dict(theirs, mine)
            log.info("model.init: %s narrowed from widths %s to %s", source,
                     [getattr(init.config, w) for w in widths], [getattr(self.model_config, w) for w in widths])
        bad = sorted(k for k in mine if k not in theirs or theirs[k].shape != mine[k].shape)
        if bad or set(theirs) - set(mine):
            raise ValueError(f"model.init: {source} has other network shapes than this model "
                             f"(first differing keys: {(bad or sorted(set(theirs) - set(mine)))[:3]})")
        self.model.load_state_dict({k: v.to(self.device) for k, v in theirs.items()})
        log.info("model.init: weights from %s", source)

    def _init_detector(self, source: str) -> None:
        """``model.detector_init``: the bird's-eye and height networks from ``source`` (a shipped
        name or a checkpoint path), whose detector must have this model's shapes."""
        _, theirs, self._detector_record = self._source_weights(source, "model.detector_init")
        mine = {k: v for k, v in self.model.state_dict().items() if k.split(".")[0] in ("birds_eye", "height")}
        bad = sorted(k for k in mine if k not in theirs or theirs[k].shape != mine[k].shape)
        if bad:
            raise ValueError(f"model.detector_init: {source} has another detector than this model "
                             f"(first differing keys: {bad[:3]})")
        self.model.load_state_dict({k: theirs[k].to(self.device) for k in mine}, strict=False)
        log.info("model.detector_init: the detection networks from %s", source)

    @property
    def is_main(self) -> bool:
        """True in one-process runs and on rank 0 (the one that writes)."""
        return self.dist is None or self.dist.is_main

    def _train_mode(self) -> None:
        self.model.train()
        if not self.cfg.optim.train_detector:  # a kept detector keeps its BatchNorm statistics too
            self.model.birds_eye.eval()
            self.model.height.eval()
        if self.cfg.optim.freeze_batchnorm:
            for module in self.model.modules():
                if isinstance(module, torch.nn.modules.batchnorm._BatchNorm):
                    module.eval()

    def _all_mean(self, row: dict[str, float]) -> dict[str, float]:
        """The logged losses averaged over the ranks (every rank has the same keys)."""
        if self.dist is None:
            return row
        import torch.distributed as tdist
        keys = sorted(row)
        values = torch.tensor([row[k] for k in keys], dtype=torch.float64, device=self.device)
        tdist.all_reduce(values)
        return {k: float(v) / self.dist.world_size for k, v in zip(keys, values.tolist())}

    def _any(self, flag: bool) -> bool:
        """``flag`` on any rank (a collective stop decision, so that no rank waits forever)."""
        if self.dist is None:
            return flag
        import torch.distributed as tdist
        value = torch.tensor([1.0 if flag else 0.0], device=self.device)
        tdist.all_reduce(value, op=tdist.ReduceOp.MAX)
        return bool(value.item() > 0)

    def _barrier(self) -> None:
        if self.dist is not None:
            import torch.distributed as tdist
            tdist.barrier()

    # ------------------------------------------------------------------------------------------
    def _mode(self, step: int) -> str:
        if self.loss_config.train_proposals == "ground_truth":
            return "ground_truth"
        return "ground_truth" if step < self.cfg.optim.ground_truth_proposal_steps else "matched"

    def _targets(self, batch: dict[str, torch.Tensor], subset: bool = False) -> PoseTargets:
        """The batch's ground truth; with ``subset`` and ``optim.joint_people``, the people the
        joint network trains on (:func:`joint_subset`)."""
        mask = None
        if subset and self.cfg.optim.joint_people:
            mask = joint_subset(batch["num_people"], batch["poses"].shape[1], batch["index"], self.cfg.seed,
                                self.cfg.optim.joint_people).to(self.device)
        return PoseTargets(batch["poses"].to(self.device), batch["num_people"].to(self.device),
                           batch["visibility"].to(self.device), mask)

    def _step(self, step: int, batch: dict[str, Any]) -> dict[str, float]:
        cfg = self.cfg
        lr = learning_rate(step, cfg)
        for opt in self.optimizers.values():
            for g in opt.param_groups:
                g["lr"] = lr
        self.model.config = self.model_config
        rig = self.rig
        setup = batch.get("setup")
        if setup is not None:  # a randomised rig: its space and heatmap geometry for this step
            self.model.config = setup.model_config(self.model.config)
            rig = setup.rig
            if setup.key != self._setup_key:
                self.model.clear_builders()  # the builder cache is keyed by rig, not by space
                self._setup_key = setup.key
        out = self.net(batch["heatmaps"].to(self.device), rig, self._targets(batch, subset=True),
                       loss_config=self._losses[self._mode(step)], teacher=self.teacher)
        zero = torch.zeros((), device=self.device)
        hdn = sum((out.losses.get(k, zero) for k in HDN_LOSSES), zero)
        jln = sum((out.losses.get(k, zero) for k in JLN_LOSSES), zero)
        acc = cfg.optim.hdn_accumulation
        step_hdn = cfg.optim.train_detector and (acc == 1 or (step + 1) % acc == 0)
        if acc == 1:
            total = hdn + jln
        else:  # the reference: (L_hdn / 4) accumulated; the 4th iteration's own HDN loss is dropped
            total = jln + (hdn / acc if (step + 1) % acc else zero)
        if acc == 1:
            self.optimizers["hdn"].zero_grad(set_to_none=True)
        self.optimizers["jln"].zero_grad(set_to_none=True)
        if total.requires_grad:  # a kept detector and no proposal for the joint network: nothing to learn
            total.backward()
        if cfg.optim.grad_clip > 0:
            for opt in self.optimizers.values():
                torch.nn.utils.clip_grad_norm_([p for g in opt.param_groups for p in g["params"]], cfg.optim.grad_clip)
        self.optimizers["jln"].step()
        if step_hdn:
            self.optimizers["hdn"].step()
            if acc > 1:
                self.optimizers["hdn"].zero_grad(set_to_none=True)
        row = {k: float(v.detach()) for k, v in out.losses.items()}
        row["total"] = float((hdn + jln).detach())
        row = self._all_mean(row)
        row["lr"] = lr
        return row

    @torch.no_grad()
    def validate(self) -> dict[str, float]:
        """Held-out scenes: the joint error on ground-truth proposals (mean |error| per
        coordinate, mm) and the full-inference metrics of :func:`evaluate_samples`."""
        assert self.val_set is not None
        model = self.model
        model.eval()
        if self._setup_key is not None:  # cached builders may hold a random step's space
            model.clear_builders()
            self._setup_key = None
        l1, n = 0.0, 0
        model.config = self.model_config
        losses = self._losses["ground_truth"]
        for chunk in batches(self.val_set, self.cfg.run.batch_size):
            batch = collate(chunk)
            out = model(batch["heatmaps"].to(self.device), self.rig, self._targets(batch), loss_config=losses)
            l1 += float(out.losses["fused"]) / losses.loss_weights.fused * len(chunk)
            n += len(chunk)
        head = "campus" if self.cfg.model.preset == "campus" else "shelf"
        metrics = evaluate_samples(model, self.rig, batches(self.val_set, self.cfg.run.batch_size), pcp_head=head)
        self._train_mode()
        return {"val_joint_l1_mm": l1 / max(n, 1), **metrics}

    # ------------------------------------------------------------------------------------------
    def _csv(self, name: str, columns: list[str], upto: int) -> tuple[Any, csv.DictWriter]:
        """Opens a CSV log for appending, dropping rows after step ``upto`` (left by a killed run)."""
        path = self.out / name
        rows: list[dict[str, str]] = []
        if path.exists() and upto > 0:
            with open(path, newline="") as f:
                rows = [r for r in csv.DictReader(f) if int(r["step"]) <= upto]
        f = open(path, "w", newline="")
        writer = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
        f.flush()
        return f, writer

    def _meta(self, elapsed: float, last: dict[str, float]) -> dict[str, Any]:
        meta = {"elapsed_s": elapsed, "cpu_s": self._cpu_s, "training_config": self.cfg.to_dict(), "last_losses": last,
                "device": str(self.device), "bf16": self.bf16, "threads": torch.get_num_threads()}
        if self._init_record:
            meta["init"] = self._init_record
        if self._detector_record:
            meta["detector_init"] = self._detector_record
        return meta

    def train(self, resume: bool = False) -> TrainResult:
        cfg, r = self.cfg, self.cfg.run
        main = self.is_main
        if not resume:
            refuse_existing_run(self.out)
        if main:
            self.out.mkdir(parents=True, exist_ok=True)
            (self.out / "config.yaml").write_text(cfg.to_yaml())
        self._barrier()
        start, elapsed = 0, 0.0
        if resume:
            folder = latest_checkpoint(self.out)
            if folder is None:
                log.warning("--resume: no checkpoint in %s; starting from step 0", self.out)
            else:
                meta = load_training_checkpoint(folder, self.model, self.optimizers)
                start, elapsed = int(meta["step"]), float(meta.get("elapsed_s", 0.0))
                self._cpu_s = float(meta.get("cpu_s", 0.0))
                log.info("resumed from %s (step %d, %.0f s trained)", folder, start, elapsed)
        if main:
            train_f, train_log = self._csv("train.csv", TRAIN_COLUMNS, start)
            val_f, val_log = self._csv("val.csv", VAL_COLUMNS, start)
        else:  # other ranks write nothing
            train_f = val_f = open(os.devnull, "w")
            train_log = csv.DictWriter(train_f, fieldnames=TRAIN_COLUMNS, extrasaction="ignore")
            val_log = csv.DictWriter(val_f, fieldnames=VAL_COLUMNS, extrasaction="ignore")
        tb = None
        if r.tensorboard and main:
            try:
                from torch.utils.tensorboard import SummaryWriter
                tb = SummaryWriter(str(self.out / "tensorboard"))
            except ImportError:
                log.warning("run.tensorboard: the tensorboard package is not installed; CSV only")
        validation: list[dict[str, float]] = []
        if r.val_every and start == 0 and self.val_set is not None:
            if main:
                v = self.validate()
                validation.append({"step": 0, **v})
                val_log.writerow({"step": 0, "elapsed_s": 0.0, **v}); val_f.flush()
            self._barrier()
        rank, world = (0, 1) if self.dist is None else (self.dist.rank, self.dist.world_size)
        loader = torch.utils.data.DataLoader(self.train_set, batch_size=r.batch_size // world,
                                             sampler=_Indices(rank_indices(start, r.steps, r.batch_size, rank, world)),
                                             collate_fn=collate, num_workers=cfg.data.workers,
                                             worker_init_fn=_worker_init if cfg.data.workers else None,
                                             prefetch_factor=4 if cfg.data.workers else None)
        from tqdm import tqdm  # type: ignore[import-untyped]
        bar = tqdm(total=r.steps, initial=start, desc=cfg.name, unit="step", dynamic_ncols=True,
                   disable=True if not main else {"auto": None, "on": False, "off": True}[r.progress])
        sums: dict[str, float] = {}
        count, window_start, last = 0, time.perf_counter(), {}
        t_last, c_last = time.perf_counter(), time.process_time()
        step = start
        try:
            for step, batch in enumerate(loader, start=start):
                row = self._step(step, batch)
                now, cpu_now = time.perf_counter(), time.process_time()
                elapsed += now - t_last
                self._cpu_s += cpu_now - c_last
                t_last, c_last = now, cpu_now
                for k, value in row.items():
                    sums[k] = sums.get(k, 0.0) + value
                count += 1
                last = row
                bar.set_postfix({k: f"{row[k]:.3g}" for k in ("heatmap_2d", "heatmap_1d", "fused", "total") if k in row})
                bar.update(1)
                done = step + 1
                if done % r.log_every == 0 or done == r.steps:
                    mean = {k: total / count for k, total in sums.items()}
                    train_log.writerow({"step": done, "elapsed_s": f"{elapsed:.2f}", "proposals": self._mode(step),
                                        "samples_per_s": f"{count * r.batch_size / (now - window_start):.3f}",
                                        "cpu_s": f"{self._cpu_s:.2f}",
                                        **{k: f"{x:.6g}" for k, x in mean.items()}})
                    train_f.flush()
                    if tb is not None:
                        for k, value in mean.items():
                            tb.add_scalar(f"train/{k}", value, done)
                    sums, count, window_start = {}, 0, now
                if r.val_every and self.val_set is not None and (done % r.val_every == 0 or done == r.steps):
                    if main:  # rank 0 validates; the other ranks wait for it
                        v = self.validate()
                        validation.append({"step": done, **v})
                        val_log.writerow({"step": done, "elapsed_s": f"{elapsed:.2f}", **v}); val_f.flush()
                        log.info("step %d: val joint L1 %.1f mm, MPJPE@500 %.1f mm, AP@25 %.3f", done,
                                 v["val_joint_l1_mm"], v["mpjpe@500"], v["ap@25"])
                        if tb is not None:
                            for k in VAL_COLUMNS[2:]:
                                if k in v and math.isfinite(v[k]):
                                    tb.add_scalar(f"val/{k}", v[k], done)
                    self._barrier()
                    t_last, c_last = time.perf_counter(), time.process_time()  # validation is not training
                out_of_time = bool(r.time_limit_s) and done < r.steps and self._any(elapsed >= r.time_limit_s)
                if (done % r.checkpoint_every == 0 or done == r.steps or out_of_time) and main:
                    self.model.config = self.model_config
                    save_training_checkpoint(self.out, done, self.model, self.optimizers, self._meta(elapsed, last),
                                             keep=r.keep_checkpoints)
                if out_of_time:
                    log.warning("run.time_limit_s: stopping after %d of %d steps (%.0f s)", done, r.steps, elapsed)
                    break
        finally:
            bar.close()
            train_f.close()
            val_f.close()
            if tb is not None:
                tb.close()
        self.model.config = self.model_config
        final = self.out / "final.safetensors"
        tmp = self.out / "final.safetensors.tmp"
        trained = step + 1 if r.steps > start else start
        if main:
            save_checkpoint(self.model, tmp, extra={"step": trained, **self._meta(elapsed, last)})
            tmp.replace(final)
            log.info("trained %d steps in %.0f s; weights in %s", trained, elapsed, final)
        self._barrier()
        return TrainResult(trained, elapsed, final, last, validation)
