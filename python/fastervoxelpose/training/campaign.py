"""The long run: one resumable command that keeps training the default models (docs/MODEL_ZOO.md).

A campaign file (``configs/campaign.yaml``) lists models, each a training config plus the weights
its first stage starts from. Every model trains in **stages**: stage ``k`` is one
``fastervoxelpose train`` run of ``stage_steps`` steps (a warm restart: a fresh optimizer and a
new cosine schedule, seed ``seed + k - 1``) from the final weights of stage ``k - 1``, in
``<output_dir>/<model>/stageNN/``. Each stage ends annealed, so each stage's final weights are a
candidate to ship, and its last validation row is a point of the model's learning curve.

* **Resumable**: a stage resumes from its newest checkpoint (``run.checkpoint_every``), finished
  stages are skipped; a campaign killed at any moment loses at most ``checkpoint_every`` steps.
* **Time limit**: every stage runs with ``run.time_limit_s`` set so that it stops, with a
  checkpoint, when the campaign's time is up (training time; the validation of a stage's end may
  add its own seconds after that).
* **Flat curves**: a model whose validation ``plateau.metric`` improved by less than
  ``plateau.min_delta`` (relative) over its last ``plateau.patience`` stages is done; the campaign
  gives its time to the others, always training the model with the fewest finished stages.
* **Portable state**: after every finished stage, and when the time limit cuts one short,
  ``<state_dir>/<model>.safetensors`` (fp16, via :func:`fastervoxelpose.runtime.zoo.export_model`) and
  ``<state_dir>/ledger.json`` (the stages, their validation rows, steps and training seconds) are
  rewritten. They are small enough to commit; a campaign on another machine without the local
  stage folders continues from them (stage ``k + 1`` from the committed weights of stage ``k``,
  a cut stage counting as finished there; the optimizer restarts at every stage anyway). On the
  machine that has the stage folders, a cut stage resumes from its checkpoint instead.
"""

from __future__ import annotations

import csv
import fcntl
import json
import os
import logging
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

from ..core.validation import read_yaml_mapping
from ..io.checkpoints import read_checkpoint_metadata
from .checkpointing import latest_checkpoint
from .config import TrainingConfig, load_config

__all__ = ["CampaignModel", "Plateau", "CampaignConfig", "StageRecord", "load_campaign", "is_flat", "Campaign",
           "CampaignResult"]

log = logging.getLogger(__name__)

#: Keys of a campaign model that the campaign sets itself, per stage.
_STAGE_KEYS = ("seed", "model.init", "run.steps", "run.output_dir", "run.time_limit_s")


@dataclass
class CampaignModel:
    """One model of a campaign.

    Args:
        name: the model's name (its folder under ``output_dir`` and ``state_dir``).
        config: its training config (YAML), relative to the campaign file.
        init: the weights of its first stage: a shipped model name or a checkpoint path (None:
            from scratch).
        stage_steps: optimizer steps per stage.
        seed: the seed of stage 1 (stage ``k``: ``seed + k - 1``).
        overrides: ``--set``-style keys applied to every stage (e.g. ``optim.lr: 1.0e-4``).
        plateau: this model's flat-curve rule: the campaign's ``plateau`` with these keys
            replaced (e.g. ``{metric: val_joint_l1_mm}`` where 8 validation scenes make
            ``mpjpe@500`` too noisy to tell a slow, steady gain from a flat curve).
    """

    name: str
    config: str
    init: str | None = None
    stage_steps: int = 800
    seed: int = 1
    overrides: dict[str, Any] = field(default_factory=dict)
    plateau: Plateau | None = None


@dataclass
class Plateau:
    """When a model's curve counts as flat: its stage-end ``metric`` (a column of ``val.csv``,
    lower is better) improved by less than ``min_delta`` (relative) over its last ``patience``
    stages, or it has finished ``max_stages``."""

    metric: str = "mpjpe@500"
    patience: int = 2
    min_delta: float = 0.02
    max_stages: int = 100


@dataclass
class CampaignConfig:
    output_dir: Path
    state_dir: Path
    models: list[CampaignModel]
    plateau: Plateau
    source: Path


@dataclass
class StageRecord:
    """A finished stage: its number, steps, training seconds and last validation row; ``cut``:
    stopped by the time limit before its last step (recorded in the state so that another
    machine continues from its weights; left out of the curve, as its schedule did not end)."""

    stage: int
    steps: int
    train_s: float
    val: dict[str, float]
    cut: bool = False


def _fields(cls: type, value: Any, where: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ValueError(f"{where}: expected a mapping, got {type(value).__name__}")
    known = set(cls.__dataclass_fields__)  # type: ignore[attr-defined]
    unknown = sorted(set(value) - known)
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown} (known: {sorted(known)})")
    return value


def load_campaign(path: str | Path) -> CampaignConfig:
    """Reads a campaign file; relative paths resolve against its folder.

    Raises:
        FileNotFoundError: the file or a model's training config does not exist.
        ValueError: an unknown key, a bad value or a model the campaign sets itself.
    """
    p = Path(path)
    doc = read_yaml_mapping(p, "campaign", "a mapping at the top level")
    unknown = sorted(set(doc) - {"output_dir", "state_dir", "models", "plateau"})
    if unknown:
        raise ValueError(f"{p}: unknown top-level keys {unknown} (known: models, output_dir, plateau, state_dir)")
    base = p.parent
    raw = doc.get("models")
    if not isinstance(raw, dict) or not raw:
        raise ValueError(f"{p}: models: expected a mapping of model name -> settings, got {raw!r}")
    base_plateau = _plateau(doc.get("plateau"), f"{p}: plateau", Plateau())
    models = []
    for name, settings in raw.items():
        where = f"{p}: models.{name}"
        values = dict(_fields(CampaignModel, {"name": name, **(settings or {})}, where))
        if not isinstance(values.get("config"), str):
            raise ValueError(f"{where}.config: expected a training config path, got {values.get('config')!r}")
        if values.get("init") is not None and not isinstance(values["init"], str):
            raise ValueError(f"{where}.init: expected a shipped model name or a path, got {values['init']!r}")
        values["config"] = str((base / values["config"]).resolve())
        if not Path(values["config"]).is_file():
            raise FileNotFoundError(f"{where}.config: {values['config']} does not exist")
        if values.get("init") and ("/" in values["init"] or values["init"].endswith(".safetensors")):
            values["init"] = str((base / values["init"]).resolve())
        values["plateau"] = _plateau(values.get("plateau"), f"{where}.plateau", base_plateau)
        model = CampaignModel(**values)
        if not isinstance(model.stage_steps, int) or model.stage_steps < 1:
            raise ValueError(f"{where}.stage_steps: expected an integer >= 1, got {model.stage_steps!r}")
        clash = sorted(set(model.overrides) & set(_STAGE_KEYS))
        if clash:
            raise ValueError(f"{where}.overrides: {clash} are set by the campaign for each stage")
        models.append(model)
    return CampaignConfig(output_dir=(base / str(doc.get("output_dir", "../out/campaign"))).resolve(),
                          state_dir=(base / str(doc.get("state_dir", "../campaign"))).resolve(),
                          models=models, plateau=base_plateau, source=p.resolve())


def _plateau(value: Any, where: str, default: Plateau) -> Plateau:
    """``default`` with the keys of ``value`` (a mapping, or None for ``default`` itself) replaced."""
    plateau = replace(default, **_fields(Plateau, value or {}, where))
    if plateau.patience < 1 or not 0 <= plateau.min_delta < 1 or plateau.max_stages < 1:
        raise ValueError(f"{where}: expected patience >= 1, 0 <= min_delta < 1, max_stages >= 1, got {plateau}")
    return plateau


def is_flat(values: list[float], plateau: Plateau) -> bool:
    """True when the last ``patience`` values (stage ends, oldest first, preceded by the start's
    value) are no better than ``(1 - min_delta)`` x the best value before them."""
    if len(values) <= plateau.patience:
        return False
    before, recent = min(values[:-plateau.patience]), min(values[-plateau.patience:])
    return recent > before * (1 - plateau.min_delta)


def _val_rows(run_dir: Path) -> list[dict[str, float]]:
    path = run_dir / "val.csv"
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return [{k: float(v) for k, v in row.items() if v not in ("", None)} for row in csv.DictReader(f)]


def _final_step(run_dir: Path) -> int | None:
    """The step recorded in a run's final weights (a time-limited run writes them early)."""
    final = run_dir / "final.safetensors"
    if not final.exists():
        return None
    return int(read_checkpoint_metadata(final)["extra"].get("step", -1))


@dataclass
class CampaignResult:
    """What one call of :meth:`Campaign.run` did: the stages it finished (model, record), the
    models whose curves are flat, and whether it stopped on the time limit."""

    finished: list[tuple[str, StageRecord]]
    flat: list[str]
    out_of_time: bool


class Campaign:
    """Runs a :class:`CampaignConfig` until its models are flat or ``time_limit_s`` is spent.

    Args:
        cfg: the campaign.
        time_limit_s: wall-clock seconds for this call (0: no limit).
        only: train only these models (default: all).
        train: runs one stage's :class:`TrainingConfig` (resuming when asked) and returns its
            training seconds; the default is :class:`~fastervoxelpose.training.loop.Trainer`
            (tests pass a stand-in).
        clock: seconds, monotonic (tests pass a fake one).
    """

    def __init__(self, cfg: CampaignConfig, time_limit_s: float = 0.0, only: list[str] | None = None,
                 train: Callable[[TrainingConfig, bool], float] | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        names = [m.name for m in cfg.models]
        unknown = sorted(set(only or []) - set(names))
        if unknown:
            raise ValueError(f"--model: unknown models {unknown} (this campaign has {names})")
        self.cfg, self.clock = cfg, clock
        self.models = [m for m in cfg.models if not only or m.name in only]
        self.deadline = clock() + time_limit_s if time_limit_s > 0 else None
        self._train = train or _run_trainer

    # --- state -------------------------------------------------------------------------------
    def stage_dir(self, model: CampaignModel, stage: int) -> Path:
        return self.cfg.output_dir / model.name / f"stage{stage:02d}"

    def ledger(self) -> dict[str, Any]:
        path = self.cfg.state_dir / "ledger.json"
        if not path.exists():
            return {}
        try:
            return json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: not valid JSON ({exc}); restore it from git or delete it") from exc

    def history(self, model: CampaignModel) -> list[StageRecord]:
        """The finished stages of ``model``: the ledger's, then the local folders' (which win)."""
        records = {r["stage"]: StageRecord(**r) for r in self.ledger().get(model.name, {}).get("stages", [])}
        stage = 1
        while True:
            run = self.stage_dir(model, stage)
            if not run.exists():
                if stage not in records:
                    break
            else:
                if _final_step(run) != model.stage_steps:
                    break
                rows = _val_rows(run)
                meta = read_checkpoint_metadata(run / "final.safetensors")["extra"]
                records[stage] = StageRecord(stage, model.stage_steps, float(meta.get("elapsed_s", 0.0)),
                                             rows[-1] if rows else {})
            stage += 1
        return [records[k] for k in sorted(records) if k < stage]

    def curve(self, model: CampaignModel) -> list[float]:
        """The plateau metric at the start (stage 1's step-0 row) and at every finished stage's end."""
        metric = self.plateau(model).metric
        values = []
        first = _val_rows(self.stage_dir(model, 1))
        start = self.ledger().get(model.name, {}).get("start") or (first[0] if first and first[0].get("step") == 0
                                                                    else None)
        if start and metric in start:
            values.append(float(start[metric]))
        values += [float(r.val[metric]) for r in self.history(model) if metric in r.val and not r.cut]
        return values

    def plateau(self, model: CampaignModel) -> Plateau:
        """The flat-curve rule of ``model``: its own where it has one, else the campaign's."""
        return model.plateau or self.cfg.plateau

    def is_done(self, model: CampaignModel) -> bool:
        plateau = self.plateau(model)
        return len(self.history(model)) >= plateau.max_stages or is_flat(self.curve(model), plateau)

    def _init_of(self, model: CampaignModel, stage: int) -> str | None:
        if stage == 1:
            return model.init
        previous = self.stage_dir(model, stage - 1) / "final.safetensors"
        if previous.exists():
            return str(previous)
        state = self.cfg.state_dir / f"{model.name}.safetensors"
        recorded = self.ledger().get(model.name, {}).get("stages", [])
        # the state holds stage - 1's final weights, or this stage's own weights where it was cut
        # (a local checkpoint of the cut stage then resumes over them)
        if state.exists() and recorded and (recorded[-1]["stage"] == stage - 1
                                            or (recorded[-1]["stage"] == stage and recorded[-1].get("cut"))):
            return str(state)
        raise FileNotFoundError(f"campaign: stage {stage} of {model.name} needs the weights of stage {stage - 1}: "
                                f"neither {previous} nor {state} (recorded as stage {stage - 1}) exists")

    def stage_config(self, model: CampaignModel, stage: int, time_limit_s: float) -> TrainingConfig:
        overrides = {**model.overrides, "seed": model.seed + stage - 1, "model.init": self._init_of(model, stage),
                     "run.steps": model.stage_steps, "run.time_limit_s": time_limit_s,
                     "run.output_dir": str(self.stage_dir(model, stage))}
        cfg = load_config(model.config, overrides)
        cfg.run.output_dir = str(self.stage_dir(model, stage))  # absolute, not against the config's folder
        return cfg

    def _save_state(self, model: CampaignModel, history: list[StageRecord]) -> None:
        """Rewrites ``<state_dir>/<model>.safetensors`` (the last stage's final weights, fp16) and
        the model's ledger entry."""
        from ..runtime.zoo import export_model

        last = history[-1]
        self.cfg.state_dir.mkdir(parents=True, exist_ok=True)
        export_model(self.stage_dir(model, last.stage) / "final.safetensors", model.name,
                     {"campaign": str(self.cfg.source), "campaign_stage": last.stage}, self.cfg.state_dir)
        first = _val_rows(self.stage_dir(model, 1))
        path = self.cfg.state_dir / "ledger.json"
        # Two campaigns on disjoint models (--model) may share the state folder: the lock makes
        # each read-modify-write of the ledger whole, so that neither drops the other's entry.
        with open(self.cfg.state_dir / ".ledger.lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            ledger = self.ledger()
            entry = ledger.get(model.name, {})
            if first and first[0].get("step") == 0:
                entry["start"] = first[0]
            entry.update({"init": model.init, "stage_steps": model.stage_steps,
                          "weights": f"{model.name}.safetensors", "stages": [r.__dict__ for r in history],
                          "steps": sum(r.steps for r in history), "train_s": sum(r.train_s for r in history)})
            ledger[model.name] = entry
            tmp = path.with_name(f"ledger.{os.getpid()}.tmp")
            tmp.write_text(json.dumps(ledger, indent=1))
            tmp.replace(path)

    # --- the loop ----------------------------------------------------------------------------
    def remaining_s(self) -> float:
        return float("inf") if self.deadline is None else self.deadline - self.clock()

    def next_model(self) -> CampaignModel | None:
        """The model to train next: one with an unfinished stage first, else the one with the
        fewest finished stages (campaign order breaks ties); None when all are done."""
        todo = [m for m in self.models if not self.is_done(m)]
        if not todo:
            return None
        for m in todo:
            if latest_checkpoint(self.stage_dir(m, len(self.history(m)) + 1)) is not None:
                return m
        return min(todo, key=lambda m: len(self.history(m)))

    def run(self, min_stage_s: float = 60.0) -> CampaignResult:
        """Trains stage after stage until every model is flat or less than ``min_stage_s`` is left."""
        finished: list[tuple[str, StageRecord]] = []
        out_of_time = False
        while True:
            model = self.next_model()
            if model is None:
                break
            if self.remaining_s() < min_stage_s:
                out_of_time = True
                break
            stage = len(self.history(model)) + 1
            run = self.stage_dir(model, stage)
            checkpoint = latest_checkpoint(run)
            trained = json.loads((checkpoint / "meta.json").read_text()).get("elapsed_s", 0.0) if checkpoint else 0.0
            # never 0 (that is "no limit" to the trainer)
            limit = 0.0 if self.deadline is None else float(trained) + max(self.remaining_s(), 1e-6)
            log.info("campaign: %s stage %d (%s), %s", model.name, stage,
                     f"resuming at step {checkpoint.name[5:].lstrip('0') or 0}" if checkpoint else "new",
                     "no time limit" if self.deadline is None else f"{self.remaining_s():.0f} s left")
            self._train(self.stage_config(model, stage, limit), checkpoint is not None)
            if _final_step(run) != model.stage_steps:  # stopped by the time limit: record the cut
                out_of_time = True
                meta = read_checkpoint_metadata(run / "final.safetensors")["extra"]
                rows = _val_rows(run)
                cut = StageRecord(stage, int(meta["step"]), float(meta.get("elapsed_s", 0.0)),
                                  rows[-1] if rows else {}, cut=True)
                self._save_state(model, self.history(model) + [cut])
                break
            history = self.history(model)
            self._save_state(model, history)
            finished.append((model.name, history[-1]))
            log.info("campaign: %s stage %d done: %s", model.name, stage,
                     ", ".join(f"{k} {v:.4g}" for k, v in history[-1].val.items() if k != "step"))
        return CampaignResult(finished, [m.name for m in self.models if self.is_done(m)], out_of_time)


def _run_trainer(cfg: TrainingConfig, resume: bool) -> float:
    from .loop import Trainer

    return Trainer(cfg).train(resume=resume).elapsed_s
