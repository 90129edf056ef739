"""``lcpipe evaluate``: every policy on the same held-out scenario seeds, metrics from the logs.

For each scenario of the evaluation config and each policy (trained checkpoints and baselines),
the simulator runs the same seeds (a paired comparison: identical traffic until the policies'
manoeuvres make it diverge) and logs every step to a dataset under ``<out>/logs/``. Every metric is
then computed **from those logs** (:mod:`lcpipe.eval.metrics`), never from simulator memory, so
``lcpipe evaluate --logs DATASET`` gives the same numbers for any dataset.

Outputs in ``<out>/``: ``summary.{md,csv,parquet}`` (one row per policy × scenario),
``episodes.parquet`` (one row per lane change), ``learning_curve.{md,csv,parquet}`` when several
checkpoints of a run are given, and ``plots/*.png`` (training curves of each run — the paper's
Fig. 4 —, the same lane change under each policy, metric distributions).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lcpipe import config
from lcpipe.config import BehaviourConfig, ScenarioConfig
from lcpipe.data.dataset import load_manifest
from lcpipe.data.reader import read_shard
from lcpipe.errors import CheckpointError, DataFormatError
from lcpipe.eval.config import EvalConfig
from lcpipe.eval.metrics import concat_columns, episode_metrics, summarize, with_labels
from lcpipe.eval.plots import plot_metric_distributions, plot_training_curves, plot_trajectories
from lcpipe.eval.tables import learning_curve, write_parquet, write_tables
from lcpipe.sim.controllers import Policy
from lcpipe.sim.runner import PolicyFactory, baseline_policy, simulate_dataset

BASELINES = ("pd", "quintic")


@dataclass(frozen=True)
class EvalPolicy:
    """A policy under evaluation: its label, how shards build it, where it came from."""

    label: str
    factory: PolicyFactory
    checkpoint: Path | None = None
    run: Path | None = None
    step: int | None = None


def _baseline_factory(name: str, cfg: ScenarioConfig, rng: np.random.Generator) -> Policy:
    """The noise-free baseline ``name`` whatever the scenario's behaviour section says."""
    return baseline_policy(dataclasses.replace(cfg, behaviour=BehaviourConfig(policy=name)), rng)


def resolve_policies(
    targets: Sequence[Path], baselines: Sequence[str], *, all_checkpoints: bool = False
) -> list[EvalPolicy]:
    """Policies for run folders / checkpoint folders and baseline names.

    A run folder means its ``last`` checkpoint, or every checkpoint with ``all_checkpoints``; a
    pointer file (``runs/<name>/checkpoints/best``) the checkpoint it names. A checkpoint named
    twice is evaluated once."""
    policies: list[EvalPolicy] = []
    for target in targets:
        from lcpipe.rl.checkpoint import load_checkpoint, resolve_checkpoint
        from lcpipe.rl.policy import checkpoint_policy_factory

        target = Path(target)
        run = target if (target / "checkpoints").is_dir() else None
        if run is not None and all_checkpoints:
            steps = sorted(p for p in (run / "checkpoints").glob("step_*") if p.is_dir())
        else:
            steps = [resolve_checkpoint(target)]
        for step_dir in steps:
            if any(p.checkpoint == step_dir for p in policies):
                continue  # named twice (e.g. a run's `last` and `best` are the same step)
            ckpt = load_checkpoint(step_dir)  # fails early, one line, on a bad checkpoint
            name = (run or step_dir.parent.parent).name
            policies.append(
                EvalPolicy(
                    label=f"{name}@{ckpt.step}",
                    factory=checkpoint_policy_factory(step_dir),
                    checkpoint=step_dir,
                    run=run or _run_of(step_dir),
                    step=ckpt.step,
                )
            )
    for name in baselines:
        if name not in BASELINES:
            raise CheckpointError(f"--baselines {name!r}: unknown baseline (use pd, quintic)")
        policies.append(EvalPolicy(name, functools.partial(_baseline_factory, name)))
    return policies


def _run_of(step_dir: Path) -> Path | None:
    run = step_dir.parent.parent
    return run if (run / "metrics.jsonl").is_file() else None


def read_agent_rows(dataset: Path) -> dict[str, np.ndarray]:
    """All ``/agents`` rows of a dataset, with a ``shard`` column (episode ids are per shard).

    Episodes that a recovery left partial (rows lost in a damaged chunk) are left out: their
    durations and returns would be wrong."""
    manifest = load_manifest(dataset)
    blocks = []
    for entry in manifest.shards:
        rows = read_shard(dataset / entry.file, ("/agents",)).columns["/agents"]
        if entry.partial_episodes:
            whole = ~np.isin(rows["episode_id"], entry.partial_episodes)
            rows = {k: v[whole] for k, v in rows.items()}
        rows["shard"] = np.full(len(rows["episode_id"]), entry.shard_index, dtype=np.int64)
        blocks.append(rows)
    rows = concat_columns(blocks) if blocks else {}
    if not blocks or len(rows["episode_id"]) == 0:
        raise DataFormatError(
            f"{dataset}: no agent messages (no lane changes logged in /agents); nothing to evaluate"
        )
    return rows


@dataclass
class EvalResult:
    summary: dict[str, np.ndarray]
    episodes: dict[str, np.ndarray]
    files: dict[str, Path] = field(default_factory=dict)


def scenario_config(cfg: EvalConfig, cfg_path: Path | None, index: int) -> ScenarioConfig:
    """The resolved scenario ``index`` of the evaluation config (base + overrides + worlds)."""
    base = None
    if cfg.base_scenario:
        base = Path(cfg.base_scenario)
        if cfg_path is not None and not base.is_absolute():
            base = cfg_path.parent / base
    scenario = cfg.scenarios[index]
    extra = [*scenario.overrides, f"run.worlds={cfg.worlds}"]
    return config.load(ScenarioConfig, base, extra)


def evaluate_policies(
    policies: Sequence[EvalPolicy],
    cfg: EvalConfig,
    out: Path,
    *,
    cfg_path: Path | None = None,
    workers: int | None = None,
    progress: Callable[[str], None] | None = None,
) -> EvalResult:
    """Run every policy on every scenario (same seeds), log to MCAP, compute metrics from logs."""
    per_episode = []
    rows_by: dict[tuple[str, str], dict[str, np.ndarray]] = {}
    for s, scenario in enumerate(cfg.scenarios):
        scn_cfg = scenario_config(cfg, cfg_path, s)
        for policy in policies:
            if progress is not None:
                progress(f"{scenario.name}: {policy.label}")
            logs = out / "logs" / scenario.name / policy.label.replace("@", "_at_")
            simulate_dataset(
                scn_cfg,
                logs,
                seed=cfg.seed,
                shards=cfg.shards,
                workers=workers,
                lane_changes=cfg.lane_changes,
                policy_name=policy.label,
                policy_factory=policy.factory,
                overwrite=True,
            )
            rows = read_agent_rows(logs)
            rows_by[(scenario.name, policy.label)] = rows
            eps = episode_metrics(rows, cfg=cfg.metrics)
            per_episode.append(with_labels(eps, policy=policy.label, scenario=scenario.name))
    episodes = concat_columns(per_episode)
    result = EvalResult(summarize(episodes, cfg=cfg.metrics), episodes)
    _write_outputs(result, out, cfg)
    _plot_comparisons(result, rows_by, out, cfg)
    _plot_training(result, policies, out)
    _learning_curve(result, policies, out)
    return result


def evaluate_logs(datasets: Sequence[Path], cfg: EvalConfig, out: Path) -> EvalResult:
    """The same metrics for whatever policy produced each dataset."""
    per_episode, rows_by = [], {}
    for dataset in datasets:
        manifest = load_manifest(dataset)
        rows = read_agent_rows(dataset)
        label, scenario = manifest.behaviour_policy, manifest.name
        rows_by[(scenario, label)] = rows
        eps = episode_metrics(rows, cfg=cfg.metrics)
        per_episode.append(with_labels(eps, policy=label, scenario=scenario))
    episodes = concat_columns(per_episode)
    result = EvalResult(summarize(episodes, cfg=cfg.metrics), episodes)
    _write_outputs(result, out, cfg)
    _plot_comparisons(result, rows_by, out, cfg)
    return result


def _write_outputs(result: EvalResult, out: Path, cfg: EvalConfig) -> None:
    for kind, path in write_tables(result.summary, out, "summary").items():
        result.files[f"summary.{kind}"] = path
    result.files["episodes.parquet"] = write_parquet(result.episodes, out / "episodes.parquet")
    (out / "eval_config.toml").write_text(config.to_toml(cfg))


def _first_lane_change(rows: dict[str, np.ndarray]) -> dict[str, np.ndarray] | None:
    """Rows of the earliest lane change (kind 0) of shard 0, world 0 — the same manoeuvre under
    every policy, since their traffic is identical until the first lane change."""
    sel = (rows["kind"] == 0) & (rows["shard"] == 0) & (rows["world"] == 0)
    if not sel.any():
        return None
    first = rows["episode_id"][sel][np.argmin(rows["time_s"][sel])]
    keep = sel & (rows["episode_id"] == first)
    return {k: v[keep] for k, v in rows.items()}


def _plot_comparisons(
    result: EvalResult,
    rows_by: dict[tuple[str, str], dict[str, np.ndarray]],
    out: Path,
    cfg: EvalConfig,
) -> None:
    scenarios = list(dict.fromkeys(s for s, _ in rows_by))
    for scenario in scenarios:
        labels = [p for s, p in rows_by if s == scenario]
        examples = {}
        for label in labels:
            ep = _first_lane_change(rows_by[(scenario, label)])
            if ep is not None:
                examples[label] = ep
        if examples:
            path = out / "plots" / f"trajectories_{scenario}.png"
            result.files[path.stem] = plot_trajectories(
                examples, path, cfg=cfg.metrics, title=f"first lane change, {scenario}"
            )
        sel = result.episodes["scenario"] == scenario
        by_policy = {
            label: {
                k: v[sel & (result.episodes["policy"] == label)] for k, v in result.episodes.items()
            }
            for label in labels
        }
        path = out / "plots" / f"distributions_{scenario}.png"
        result.files[path.stem] = plot_metric_distributions(
            by_policy, path, cfg=cfg.metrics, title=f"lane changes, {scenario}"
        )


def _plot_training(result: EvalResult, policies: Sequence[EvalPolicy], out: Path) -> None:
    from lcpipe.rl.metrics import read_metrics

    for run in dict.fromkeys(p.run for p in policies if p.run is not None):
        log = run / "metrics.jsonl"
        if not log.is_file():
            continue
        updates = read_metrics(log, kind="update")
        episodes = read_metrics(log, kind="episode")
        loss = {
            "step": np.array([r["step"] for r in updates]),
            "td_loss": np.array(
                [np.nan if r["td_loss"] is None else r["td_loss"] for r in updates]
            ),
        }
        ep = {
            "step": np.array([r["step"] for r in episodes]),
            "R": np.array([r["total_reward"] for r in episodes]),
            "R_acce": np.array([r["reward_acce"] for r in episodes]),
            "R_rate": np.array([r["reward_rate"] for r in episodes]),
            "R_time": np.array([r["reward_time"] for r in episodes]),
        }
        path = out / "plots" / f"training_{run.name}.png"
        result.files[path.stem] = plot_training_curves(
            loss, ep, path, title=f"training, {run.name}"
        )


def _learning_curve(result: EvalResult, policies: Sequence[EvalPolicy], out: Path) -> None:
    by_run: dict[Path, list[EvalPolicy]] = {}
    for p in policies:
        if p.run is not None and p.step is not None:
            by_run.setdefault(p.run, []).append(p)
    summaries = {}
    for entries in by_run.values():
        if len(entries) < 2:
            continue
        for p in entries:
            sel = result.summary["policy"] == p.label
            summaries[p.step] = {k: v[sel] for k, v in result.summary.items()}
    if summaries:
        curve = learning_curve(summaries)
        for kind, path in write_tables(curve, out, "learning_curve").items():
            result.files[f"learning_curve.{kind}"] = path
