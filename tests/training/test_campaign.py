"""The campaign (the long run): stages chained from each other's final weights, resume after a
time-limited stop to the same weights as an uninterrupted run, flat curves, and the committed
state a campaign on another machine continues from. Tiny models keep it fast."""

from __future__ import annotations

import datetime as dt
import fcntl
import json
import shutil
import threading
import time
from pathlib import Path

import pytest
import torch
import yaml

from fastervoxelpose.io.checkpoints import load_checkpoint
from fastervoxelpose.cli import main as cli_main
from fastervoxelpose.training.campaign import Campaign, Plateau, is_flat, load_campaign
from fastervoxelpose.cli.campaign import parse_duration, seconds_until

from test_training import write_config


@pytest.fixture(autouse=True)
def _restore_torch_threads():
    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


def write_campaign(tmp_path: Path, max_stages: int = 2, **model) -> Path:
    write_config(tmp_path, run={"val_every": 4, "val_scenes": 2, "checkpoint_every": 2})
    doc = {"output_dir": "out", "state_dir": "state",
           "plateau": {"metric": "val_joint_l1_mm", "patience": 2, "min_delta": 0.0, "max_stages": max_stages},
           "models": {"tiny": {"config": "tiny.yaml", "init": None, "stage_steps": 4, "seed": 3, **model}}}
    path = tmp_path / "campaign.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def stage_config(tmp_path: Path, stage: int) -> dict:
    return yaml.safe_load((tmp_path / "out" / "tiny" / f"stage{stage:02d}" / "config.yaml").read_text())


def test_stages_chain_and_another_machine_continues_from_the_committed_state(tmp_path):
    cfg = load_campaign(write_campaign(tmp_path))
    result = Campaign(cfg).run()
    assert [(name, r.stage, r.steps) for name, r in result.finished] == [("tiny", 1, 4), ("tiny", 2, 4)]
    assert result.flat == ["tiny"] and not result.out_of_time  # max_stages reached
    first, second = stage_config(tmp_path, 1), stage_config(tmp_path, 2)
    assert (first["seed"], second["seed"]) == (3, 4)
    assert first["model"]["init"] is None
    assert second["model"]["init"] == str(tmp_path / "out" / "tiny" / "stage01" / "final.safetensors")
    ledger = json.loads((tmp_path / "state" / "ledger.json").read_text())["tiny"]
    assert [s["stage"] for s in ledger["stages"]] == [1, 2] and ledger["steps"] == 8
    assert ledger["start"]["step"] == 0 and "val_joint_l1_mm" in ledger["stages"][1]["val"]
    # the state weights are stage 2's, in fp16
    state = load_checkpoint(tmp_path / "state" / "tiny.safetensors").state_dict()
    final = load_checkpoint(tmp_path / "out" / "tiny" / "stage02" / "final.safetensors").state_dict()
    for k, v in final.items():
        if v.is_floating_point():
            torch.testing.assert_close(state[k], v.half().float(), rtol=0, atol=0)
    assert Campaign(cfg).run().finished == []  # nothing left to do

    # another machine: no local stages, only the committed state; one more stage allowed
    shutil.rmtree(tmp_path / "out")
    cfg = load_campaign(write_campaign(tmp_path, max_stages=3))
    campaign = Campaign(cfg)
    assert [r.stage for r in campaign.history(cfg.models[0])] == [1, 2]
    assert [name for name, _ in campaign.run().finished] == ["tiny"]
    assert stage_config(tmp_path, 3)["model"]["init"] == str(tmp_path / "state" / "tiny.safetensors")
    assert [s["stage"] for s in json.loads((tmp_path / "state" / "ledger.json").read_text())["tiny"]["stages"]] == [1, 2, 3]


def test_a_time_limited_stop_resumes_to_the_uninterrupted_weights(tmp_path):
    cfg = load_campaign(write_campaign(tmp_path, max_stages=1))
    stopped = Campaign(cfg, time_limit_s=1e-3).run(min_stage_s=0.0)  # stops after the first step
    assert stopped.out_of_time and stopped.finished == []
    # the cut stage is in the portable state, for another machine
    ledger = json.loads((tmp_path / "state" / "ledger.json").read_text())["tiny"]
    assert ledger["stages"] == [{**ledger["stages"][0], "stage": 1, "steps": 1, "cut": True}]
    assert (tmp_path / "state" / "tiny.safetensors").exists()
    resumed = Campaign(cfg).run()  # here, the stage resumes from its checkpoint
    assert [r.stage for _, r in resumed.finished] == [1] and not resumed.finished[0][1].cut
    assert not json.loads((tmp_path / "state" / "ledger.json").read_text())["tiny"]["stages"][0]["cut"]

    (tmp_path / "ref").mkdir()  # the same campaign, uninterrupted, in its own folders
    Campaign(load_campaign(write_campaign(tmp_path / "ref", max_stages=1))).run()
    a = load_checkpoint(tmp_path / "out" / "tiny" / "stage01" / "final.safetensors").state_dict()
    b = load_checkpoint(tmp_path / "ref" / "out" / "tiny" / "stage01" / "final.safetensors").state_dict()
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_another_machine_continues_after_a_cut_stage(tmp_path):
    cfg = load_campaign(write_campaign(tmp_path, max_stages=2))
    assert Campaign(cfg, time_limit_s=1e-3).run(min_stage_s=0.0).out_of_time
    shutil.rmtree(tmp_path / "out")
    campaign = Campaign(cfg)
    assert [(r.stage, r.cut) for r in campaign.history(cfg.models[0])] == [(1, True)]
    assert len(campaign.curve(cfg.models[0])) == 1  # the start (kept in the ledger); a cut stage is no point
    assert [r.stage for _, r in campaign.run().finished] == [2]
    assert stage_config(tmp_path, 2)["model"]["init"] == str(tmp_path / "state" / "tiny.safetensors")


def test_a_cut_later_stage_resumes_here_without_the_stage_before_it(tmp_path):
    """Stage 2 cut, and stage 1's folder gone (it was trained elsewhere): the stage resumes from
    its own checkpoint, with the committed state standing in for stage 1's weights."""
    cfg = load_campaign(write_campaign(tmp_path, max_stages=2))
    Campaign(cfg).run()
    shutil.rmtree(tmp_path / "out" / "tiny" / "stage02")
    shutil.rmtree(tmp_path / "state")
    Campaign(cfg, time_limit_s=1e-3, clock=lambda: 0.0).run(min_stage_s=0.0)  # stage 2 cut after a step
    shutil.rmtree(tmp_path / "out" / "tiny" / "stage01")
    campaign = Campaign(cfg)
    assert [r.stage for r in campaign.history(cfg.models[0])] == [1]
    assert [r.stage for _, r in campaign.run().finished] == [2]


def test_two_campaigns_on_disjoint_models_share_the_ledger(tmp_path):
    """A second process trains another model (``--model``) into the same state folder: its ledger
    write waits for the lock, and neither drops the other's entry."""
    path = write_campaign(tmp_path, max_stages=1)
    doc = yaml.safe_load(path.read_text())
    doc["models"]["other"] = {**doc["models"]["tiny"], "seed": 5}
    path.write_text(yaml.safe_dump(doc))
    cfg = load_campaign(path)
    Campaign(cfg, only=["tiny"]).run()
    other = threading.Thread(target=lambda: Campaign(cfg, only=["other"]).run())
    with open(tmp_path / "state" / ".ledger.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # the first campaign, in the middle of its own write
        other.start()
        final = tmp_path / "out" / "other" / "stage01" / "final.safetensors"
        deadline = time.monotonic() + 120
        while not final.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        other.join(2.0)
        assert final.exists() and other.is_alive()  # trained, and waiting to write the ledger
        ledger = json.loads((tmp_path / "state" / "ledger.json").read_text())
        ledger["tiny"]["note"] = "written while the lock was held"
        (tmp_path / "state" / "ledger.json").write_text(json.dumps(ledger))
    other.join(120)
    ledger = json.loads((tmp_path / "state" / "ledger.json").read_text())
    assert sorted(ledger) == ["other", "tiny"] and ledger["tiny"]["note"] == "written while the lock was held"


def test_no_stage_starts_with_too_little_time_left(tmp_path):
    cfg = load_campaign(write_campaign(tmp_path))
    result = Campaign(cfg, time_limit_s=30.0).run(min_stage_s=60.0)
    assert result.out_of_time and not (tmp_path / "out").exists()


def test_flat_curves():
    plateau = Plateau(patience=2, min_delta=0.05)
    assert not is_flat([100.0, 90.0], plateau)  # too few stages to tell
    assert not is_flat([100.0, 90.0, 80.0], plateau)
    assert not is_flat([100.0, 90.0, 95.0, 85.0], plateau)  # 85 < 0.95 x 90
    assert is_flat([100.0, 90.0, 88.0, 87.0], plateau)  # 87 > 0.95 x 90
    assert is_flat([100.0, 90.0, 95.0, 92.0], plateau)


def test_a_model_may_replace_keys_of_the_campaigns_plateau(tmp_path):
    cfg = load_campaign(write_campaign(tmp_path, plateau={"metric": "mpjpe@500", "patience": 3}))
    (model,) = cfg.models
    assert model.plateau == Plateau(metric="mpjpe@500", patience=3, min_delta=0.0, max_stages=2)
    assert cfg.plateau.metric == "val_joint_l1_mm"  # the campaign's own rule is unchanged
    campaign = Campaign(cfg)
    assert campaign.plateau(model) is model.plateau
    bad = write_campaign(tmp_path, plateau={"patience": 0})
    with pytest.raises(ValueError, match=r"models.tiny.plateau: expected patience >= 1"):
        load_campaign(bad)
    bad = write_campaign(tmp_path, plateau={"metrik": "x"})
    with pytest.raises(ValueError, match=r"models.tiny.plateau: unknown keys \['metrik'\]"):
        load_campaign(bad)


def test_campaign_file_errors_name_the_file_and_key(tmp_path):
    path = write_campaign(tmp_path)
    doc = yaml.safe_load(path.read_text())
    bad = tmp_path / "bad.yaml"
    for change, message in [({"modelz": {}}, r"bad.yaml: unknown top-level keys \['modelz'\]"),
                            ({"models": {"tiny": {"config": "tiny.yaml", "stage_stepz": 3}}},
                             r"models.tiny: unknown keys \['stage_stepz'\]"),
                            ({"models": {"tiny": {"config": "tiny.yaml", "overrides": {"run.steps": 3}}}},
                             r"models.tiny.overrides: \['run.steps'\] are set by the campaign"),
                            ({"models": {"tiny": {"config": "tiny.yaml", "stage_steps": 0}}}, "stage_steps"),
                            ({"plateau": {"patience": 0}}, "plateau")]:
        bad.write_text(yaml.safe_dump({**doc, **change}))
        with pytest.raises(ValueError, match=message):
            load_campaign(bad)
    bad.write_text(yaml.safe_dump({**doc, "models": {"tiny": {"config": "nope.yaml"}}}))
    with pytest.raises(FileNotFoundError, match="models.tiny.config"):
        load_campaign(bad)
    with pytest.raises(ValueError, match=r"--model: unknown models \['big'\]"):
        Campaign(load_campaign(path), only=["big"])


def test_time_arguments():
    assert parse_duration("5400") == 5400 and parse_duration("90m") == 5400 and parse_duration("1.5h") == 5400
    with pytest.raises(ValueError, match="--time-limit"):
        parse_duration("an hour")
    now = dt.datetime(2026, 12, 17, 11, 30, tzinfo=dt.timezone.utc)
    assert seconds_until("13:50", now) == 8400
    assert seconds_until("11:00", now) == 23.5 * 3600  # tomorrow
    with pytest.raises(ValueError, match="--until"):
        seconds_until("1350", now)


def test_cli_trains_then_reports_the_status(tmp_path, capsys):
    path = write_campaign(tmp_path, max_stages=1)
    assert cli_main(["campaign", "--config", str(path), "--time-limit", "10m"]) == 0
    assert "tiny stage 1: 4 steps" in capsys.readouterr().out
    assert cli_main(["campaign", "--config", str(path), "--status"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("tiny: 1 stages of 4 steps") and " h trained; " in out and out.strip().endswith("flat")
