"""``lcpipe pipeline``: simulate → train from the logs → evaluate, from one small config.

The pipeline config names the three stage configs (paths relative to itself) and the sizes of a
run; each stage is the same entry function its own command calls, and the products land where
the commands put them: ``datasets/<name>/``, ``runs/<name>/``, ``results/<name>/``.
"""

from __future__ import annotations

import dataclasses
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

from lcpipe import config
from lcpipe.config import ScenarioConfig, param


@dataclasses.dataclass(frozen=True)
class SimulateStage:
    shards: int = param(2, "shards of the behaviour dataset", lo=1)
    duration_s: float = param(120.0, "logged simulated time per shard [s]", lo=1.0)
    worlds: int = param(32, "worlds per shard", lo=1)
    policy: str = param("pd", "behaviour policy: pd | quintic")
    noise: str = param("gaussian", "exploration noise of the behaviour policy: gaussian | ou")
    noise_std_radps2: float = param(0.1, "exploration noise std [rad/s^2]", lo=0.0)
    command_rate_per_s: float = param(0.05, "lane-change commands per vehicle [1/s]", lo=0.0)
    seed: int = param(0, "seed of the behaviour dataset", lo=0)


@dataclasses.dataclass(frozen=True)
class PipelineConfig:
    """One small end-to-end experiment."""

    name: str = param("quickstart", "names datasets/<name>, runs/<name>, results/<name>")
    scenario: str = param("paper.toml", "scenario TOML (relative to this file)")
    train: str = param("train/extended_offline.toml", "training TOML (relative to this file)")
    evaluate: str = param("eval/paper.toml", "evaluation TOML (relative to this file)")
    simulate: SimulateStage = SimulateStage()
    train_overrides: tuple[str, ...] = param((), "dotted overrides of the training config")
    evaluate_overrides: tuple[str, ...] = param((), "dotted overrides of the evaluation config")
    baselines: tuple[str, ...] = param(("pd", "quintic"), "baselines compared with the run")


def run_pipeline(
    cfg_path: Path,
    overrides: list[str],
    *,
    root: Path = Path("."),
    workers: int | None = None,
    say: Callable[[str], None] = print,
    on_log: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Run the three stages; returns the evaluation result and the products' paths."""
    from lcpipe.eval.config import EvalConfig
    from lcpipe.eval.evaluate import evaluate_policies, resolve_policies
    from lcpipe.rl.config import TrainConfig
    from lcpipe.rl.run import train_offline
    from lcpipe.sim.runner import simulate_dataset

    cfg = config.load(PipelineConfig, cfg_path, overrides)
    here = cfg_path.parent
    sim = cfg.simulate
    scenario = config.load(
        ScenarioConfig,
        here / cfg.scenario,
        [
            f"run.worlds={sim.worlds}",
            f"run.duration_s={sim.duration_s}",
            f"lane_change.command_rate_per_s={sim.command_rate_per_s}",
            f"behaviour.policy='{sim.policy}'",
            f"behaviour.noise='{sim.noise}'",
            f"behaviour.noise_std_radps2={sim.noise_std_radps2}",
        ],
    )
    dataset = root / "datasets" / cfg.name
    run_dir = root / "runs" / cfg.name
    results = root / "results" / cfg.name
    say(f"1/3 simulate → {dataset}")
    summary = simulate_dataset(
        scenario, dataset, seed=sim.seed, shards=sim.shards, workers=workers, overwrite=True
    )
    say(
        f"    {summary.vehicle_steps:,} vehicle-steps, "
        f"{sum(summary.lane_changes.values()):,} lane changes, {summary.wall_s:.1f} s"
    )
    train_cfg = config.load(
        TrainConfig, here / cfg.train, [*cfg.train_overrides, f"name={cfg.name}"]
    )
    if run_dir.exists():
        shutil.rmtree(run_dir)  # the pipeline's own product, remade from scratch
    say(f"2/3 train --from-logs {dataset} → {run_dir} ({train_cfg.steps:,} steps)")
    report = train_offline(train_cfg, [dataset], run_dir, on_log=on_log)
    say(f"    {report['updates per s']:,.0f} updates/s")
    eval_path = here / cfg.evaluate
    eval_cfg = config.load(EvalConfig, eval_path, list(cfg.evaluate_overrides))
    say(f"3/3 evaluate {run_dir} vs {', '.join(cfg.baselines)} → {results}")
    policies = resolve_policies([run_dir], list(cfg.baselines))
    result = evaluate_policies(policies, eval_cfg, results, cfg_path=eval_path, workers=workers)
    return {"result": result, "dataset": dataset, "run": run_dir, "results": results}
