"""``fastervoxelpose campaign --config FILE [--time-limit 2h | --until HH:MM] [--model NAME] [--status]``."""

from __future__ import annotations

import argparse
import datetime as dt
import json
import logging
import re

from ..training.campaign import Campaign, load_campaign
from ..training.checkpointing import latest_checkpoint

log = logging.getLogger(__name__)

_DURATION = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*([smh]?)\s*$")


def parse_duration(text: str) -> float:
    """Seconds from ``5400``, ``90m``, ``1.5h`` or ``30s``."""
    m = _DURATION.match(text)
    if not m:
        raise ValueError(f"--time-limit: expected seconds or a number with s, m or h (e.g. 90m, 1.5h), got {text!r}")
    return float(m.group(1)) * {"": 1, "s": 1, "m": 60, "h": 3600}[m.group(2)]


def seconds_until(text: str, now: dt.datetime | None = None) -> float:
    """Seconds from ``now`` (UTC) to the next ``HH:MM`` UTC."""
    try:
        hour, minute = (int(v) for v in text.split(":"))
        target_time = dt.time(hour, minute)
    except ValueError as exc:
        raise ValueError(f"--until: expected HH:MM (UTC), got {text!r}") from exc
    now = now or dt.datetime.now(dt.timezone.utc)
    target = dt.datetime.combine(now.date(), target_time, tzinfo=dt.timezone.utc)
    if target <= now:
        target += dt.timedelta(days=1)
    return (target - now).total_seconds()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="campaign file (YAML), e.g. configs/campaign.yaml")
    limit = parser.add_mutually_exclusive_group()
    limit.add_argument("--time-limit", help="stop after this long (seconds, or e.g. 90m, 1.5h); stages resume later")
    limit.add_argument("--until", metavar="HH:MM", help="stop at this UTC time")
    parser.add_argument("--model", action="append", default=[], metavar="NAME",
                        help="train only this model (repeatable; default: every model of the campaign)")
    parser.add_argument("--status", action="store_true", help="print each model's stages and curve, train nothing")


def run(args: argparse.Namespace) -> int:
    cfg = load_campaign(args.config)
    limit = parse_duration(args.time_limit) if args.time_limit else seconds_until(args.until) if args.until else 0.0
    campaign = Campaign(cfg, limit, only=args.model or None)
    if args.status:
        for model in campaign.models:
            metric = campaign.plateau(model).metric
            history = campaign.history(model)
            curve = " -> ".join(f"{v:.1f}" for v in campaign.curve(model)) or "-"
            hours = sum(r.train_s for r in history) / 3600
            state = "flat" if campaign.is_done(model) else "training"
            checkpoint = latest_checkpoint(campaign.stage_dir(model, len(history) + 1))
            if checkpoint is not None:
                meta = json.loads((checkpoint / "meta.json").read_text())
                state += (f"; stage {len(history) + 1} at step {meta['step']} of {model.stage_steps} "
                          f"({meta.get('elapsed_s', 0.0) / 3600:.2f} h trained)")
            print(f"{model.name}: {len(history)} stages of {model.stage_steps} steps, {hours:.2f} h trained; "
                  f"{metric} (start, stage ends): {curve}; {state}")
        return 0
    result = campaign.run()
    metrics = {m.name: campaign.plateau(m).metric for m in campaign.models}
    for name, record in result.finished:
        print(f"{name} stage {record.stage}: {record.steps} steps, {record.train_s:.0f} s, "
              f"{metrics[name]} {record.val.get(metrics[name], float('nan')):.1f}")
    if result.out_of_time:
        print("stopped on the time limit; run the same command again to continue")
    elif len(result.flat) == len(campaign.models):
        print(f"every model's curve is flat: {', '.join(f'{n} ({metrics[n]})' for n in result.flat)}")
    return 0
