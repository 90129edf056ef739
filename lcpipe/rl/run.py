"""Entry functions of ``lcpipe train``: offline from logged datasets, or online with the simulator.

Both call the same loop (:func:`lcpipe.rl.trainer.train`); only the transition source differs.
Each returns a flat report for the terminal table; the run folder keeps the details
(``datasets.json`` offline, ``scenario.toml`` and ``dataset/`` online).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from lcpipe import config
from lcpipe.config import ScenarioConfig
from lcpipe.data.transitions import expand_dataset_paths, load_transitions
from lcpipe.rl.actor import ActorProcessSource
from lcpipe.rl.config import TrainConfig
from lcpipe.rl.diagnostics import overestimation_report
from lcpipe.rl.online import OnlineSource
from lcpipe.rl.selection import best_checkpoint
from lcpipe.rl.source import ArraySource
from lcpipe.rl.trainer import CHECKPOINTS, train

OnLog = Callable[[dict[str, Any]], None] | None


def train_offline(
    cfg: TrainConfig,
    datasets: Sequence[str | Path],
    run_dir: Path,
    *,
    resume: bool = False,
    on_log: OnLog = None,
) -> dict[str, Any]:
    """Train from the datasets' train split; score Q against the eval split's logged returns."""
    folders = expand_dataset_paths(datasets)
    splits, load = load_transitions(
        folders, cfg.observation, cfg.reward, max_transitions=cfg.replay_capacity
    )
    result = train(
        cfg, ArraySource(splits["train"], load.dataset_ids), run_dir, resume=resume, on_log=on_log
    )
    held_out = splits["eval"] if len(splits["eval"]["action"]) else splits["train"]
    diag = overestimation_report(result.model, held_out, cfg.gamma)
    record = {
        "datasets": [str(f) for f in folders],
        "dataset_ids": load.dataset_ids,
        "shards": load.shards,
        "recovered_shards": load.recovered_shards,
        "warnings": load.warnings,
        "transitions": load.transitions,
        "episodes": load.episodes,
        "cut_episodes": load.cut_episodes,
        "overestimation_on_eval_split": diag,
    }
    (Path(run_dir) / "datasets.json").write_text(json.dumps(record, indent=2) + "\n")
    return {
        "mode": "offline",
        "steps": result.step,
        "updates per s": result.updates_per_s,
        "train transitions": load.transitions["train"],
        "eval transitions": load.transitions["eval"],
        "recovered shards": load.recovered_shards,
        "Q bias vs logged return (eval)": diag["q_bias"],
        "C(s0) bias vs logged return (eval)": diag["c0_bias"],
        "checkpoint": str(result.checkpoint),
    }


def train_online(
    cfg: TrainConfig,
    scenario: ScenarioConfig,
    run_dir: Path,
    *,
    resume: bool = False,
    on_log: OnLog = None,
) -> dict[str, Any]:
    """Train with the simulator in the loop; every step is logged to ``run_dir/dataset/``."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "scenario.toml").write_text(config.to_toml(scenario))
    source_type = ActorProcessSource if cfg.online.actor_process else OnlineSource
    with source_type(scenario, cfg, run_dir) as source:
        result = train(cfg, source, run_dir, resume=resume, on_log=on_log)
    counts = source.counts
    report: dict[str, Any] = {
        "mode": "online",
        "steps": result.step,
        "updates per s": result.updates_per_s,
        "worlds": scenario.run.worlds,
    }
    report.update({f"lane changes {k}": v for k, v in counts.lane_changes.items()})
    report["logged dataset"] = str(source.dataset)
    report["checkpoint"] = str(result.checkpoint)
    best = best_checkpoint(run_dir / CHECKPOINTS)
    if best is not None:
        report["best checkpoint"] = f"{best[0]} ({100 * best[1]:.1f}% completed in training)"
    return report
