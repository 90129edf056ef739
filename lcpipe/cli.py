"""The ``lcpipe`` command line: parses options, loads config, calls one entry function per command.

Library code raises :class:`~lcpipe.errors.LcpipeError` subclasses with one-line messages; this is
the only place that turns them into ``error: ...`` on stderr and a non-zero exit.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from lcpipe import config
from lcpipe.cli_common import console, out_console, user_errors
from lcpipe.cli_dataset import dataset_app
from lcpipe.config import ScenarioConfig
from lcpipe.errors import ConfigError

app = typer.Typer(
    help="lcpipe: simulate lane changes, train quadratic-Q controllers, evaluate them.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)
config_app = typer.Typer(help="Inspect configs.", no_args_is_help=True)
app.add_typer(config_app, name="config")
app.add_typer(dataset_app, name="dataset")
ConfigOpt = Annotated[Path, typer.Option("--config", "-c", help="scenario TOML (configs/*.toml)")]
SetOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--set", help="dotted override KEY=VALUE, e.g. traffic.departure_interval_s=[4,8]"
    ),
]


def load_scenario(path: Path | None, overrides: list[str] | None) -> ScenarioConfig:
    return config.load(ScenarioConfig, path, overrides or [])


@config_app.command("show")
@user_errors
def config_show(
    config_path: Annotated[Path | None, typer.Option("--config", "-c")] = None,
    overrides: SetOpt = None,
    kind: Annotated[str, typer.Option(help="scenario | train | eval")] = "scenario",
) -> None:
    """Print the resolved config (defaults + file + overrides) as TOML."""
    cls = _config_class(kind)
    out_console.print(config.to_toml(config.load(cls, config_path, overrides or [])), end="")


def _config_class(kind: str) -> type:
    if kind == "scenario":
        return ScenarioConfig
    if kind == "train":
        from lcpipe.rl.config import TrainConfig

        return TrainConfig
    if kind == "eval":
        from lcpipe.eval.config import EvalConfig

        return EvalConfig
    raise typer.BadParameter(f"--kind {kind!r}: use scenario, train or eval")


@app.command()
@user_errors
def simulate(
    config_path: ConfigOpt = Path("configs/paper.toml"),
    out: Annotated[
        Path, typer.Option("--out", "-o", help="dataset folder, e.g. datasets/paper")
    ] = Path("datasets/paper"),
    seed: Annotated[int, typer.Option(help="base seed; shard k uses SeedSequence(seed, k)")] = 0,
    duration_s: Annotated[
        float | None, typer.Option("--duration-s", help="logged simulated time per shard [s]")
    ] = None,
    lane_changes: Annotated[
        int | None, typer.Option("--lane-changes", help="stop after this many lane changes in all")
    ] = None,
    policy: Annotated[
        str | None, typer.Option(help="pd | quintic | path of a trained checkpoint")
    ] = None,
    explore_noise: Annotated[
        float | None, typer.Option("--explore-noise", help="exploration noise std [rad/s^2]")
    ] = None,
    noise_kind: Annotated[str, typer.Option(help="gaussian | ou")] = "gaussian",
    shards: Annotated[int, typer.Option(min=1, help="independent shards (one file each)")] = 2,
    workers: Annotated[
        int | None, typer.Option(min=1, help="worker processes (default: the machine's cores)")
    ] = None,
    foxglove: Annotated[bool, typer.Option(help="add a foxglove.SceneUpdate /scene topic")] = False,
    overwrite: Annotated[bool, typer.Option(help="replace an existing dataset")] = False,
    overrides: SetOpt = None,
) -> None:
    """Simulate the scenario and log every step to MCAP shards forming a dataset."""
    from lcpipe.sim.runner import simulate_dataset

    extra = list(overrides or [])
    if duration_s is not None:
        extra.append(f"run.duration_s={duration_s}")
    if policy is not None:
        extra.append(f"behaviour.policy='{policy}'")
    if explore_noise is not None:
        extra += [f"behaviour.noise='{noise_kind}'", f"behaviour.noise_std_radps2={explore_noise}"]
    cfg = load_scenario(config_path, extra)
    factory = _policy_factory(cfg.behaviour.policy)
    steps_per_shard = round(cfg.run.duration_s / cfg.run.dt_s)
    total = lane_changes if lane_changes is not None else steps_per_shard * shards
    with _progress() as bar:
        task = bar.add_task("simulating", total=total, lane_changes="lane changes 0")
        state: dict[int, tuple[int, int]] = {}

        def on_progress(shard: int, steps: int, lcs: int) -> None:
            state[shard] = (steps, lcs)
            done_steps = sum(s for s, _ in state.values())
            done_lcs = sum(c for _, c in state.values())
            bar.update(
                task,
                completed=done_lcs if lane_changes is not None else done_steps,
                lane_changes=f"lane changes {done_lcs}",
            )

        summary = simulate_dataset(
            cfg,
            out,
            seed=seed,
            shards=shards,
            workers=workers,
            lane_changes=lane_changes,
            policy_factory=factory,
            foxglove=foxglove,
            overwrite=overwrite,
            progress=on_progress,
        )
    table = Table(title=f"dataset {summary.dataset}")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    table.add_row("shards", str(summary.shards))
    table.add_row("simulated time per world, all shards", f"{summary.simulated_time_s:,.1f} s")
    table.add_row("worlds per shard", str(cfg.run.worlds))
    table.add_row("vehicle-steps", f"{summary.vehicle_steps:,}")
    for name, n in summary.lane_changes.items():
        table.add_row(f"lane changes {name}", f"{n:,}")
    table.add_row("bytes written", f"{summary.bytes_written / 1e6:,.2f} MB")
    table.add_row("wall time", f"{summary.wall_s:,.1f} s")
    table.add_row("throughput", f"{summary.vehicle_steps_per_s:,.0f} vehicle-steps/s")
    out_console.print(table)


@app.command()
@user_errors
def train(
    config_path: Annotated[
        Path, typer.Option("--config", "-c", help="training TOML (configs/train/*.toml)")
    ] = Path("configs/train/extended.toml"),
    out: Annotated[Path | None, typer.Option("--out", "-o", help="run folder runs/<name>")] = None,
    from_logs: Annotated[
        list[str] | None,
        typer.Option(
            "--from-logs",
            help="dataset folder, glob or URL; more may follow (or repeat the option); offline",
        ),
    ] = None,
    scenario: Annotated[
        Path, typer.Option(help="online: scenario TOML of the simulator in the loop")
    ] = Path("configs/paper.toml"),
    scenario_set: Annotated[
        list[str] | None, typer.Option("--scenario-set", help="online: scenario override")
    ] = None,
    resume: Annotated[bool, typer.Option(help="continue the run from its last checkpoint")] = False,
    overrides: SetOpt = None,
    more_datasets: Annotated[
        list[str] | None,
        typer.Argument(help="more datasets after --from-logs: --from-logs A B C reads all three"),
    ] = None,
) -> None:
    """Train the quadratic-Q controller: offline from logged datasets, or online (simulator in the
    loop, every step logged to runs/<name>/dataset/)."""
    from lcpipe.data.remote import resolve_dataset
    from lcpipe.rl.config import TrainConfig
    from lcpipe.rl.run import train_offline, train_online

    cfg = config.load(TrainConfig, config_path, overrides or [])
    run_dir = out or Path("runs") / cfg.name
    with _progress() as bar:
        task = bar.add_task("training", total=cfg.steps, lane_changes="-")

        def on_log(record: dict) -> None:
            bar.update(task, completed=record["step"], lane_changes=f"loss {record['td_loss']:.4f}")

        if more_datasets and not from_logs:
            raise ConfigError(
                f"{more_datasets[0]}: dataset arguments are for offline training; "
                "name them after --from-logs"
            )
        if from_logs:
            datasets = [resolve_dataset(d) for d in [*from_logs, *(more_datasets or [])]]
            report = train_offline(cfg, datasets, run_dir, resume=resume, on_log=on_log)
        else:
            scn = load_scenario(scenario, [*cfg.online.scenario_overrides(), *(scenario_set or [])])
            report = train_online(cfg, scn, run_dir, resume=resume, on_log=on_log)
    table = Table(title=f"run {run_dir}")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    for key, value in report.items():
        table.add_row(key, f"{value:,.4g}" if isinstance(value, float) else str(value))
    out_console.print(table)


@app.command()
@user_errors
def evaluate(
    targets: Annotated[
        list[Path] | None, typer.Argument(help="run folders or checkpoint folders")
    ] = None,
    baselines: Annotated[
        str, typer.Option(help="comma-separated: pd,quintic (or '')")
    ] = "pd,quintic",
    config_path: Annotated[
        Path, typer.Option("--config", "-c", help="evaluation TOML (configs/eval/*.toml)")
    ] = Path("configs/eval/paper.toml"),
    logs: Annotated[
        list[str] | None,
        typer.Option("--logs", help="evaluate a logged dataset (folder or URL) instead"),
    ] = None,
    lane_changes: Annotated[
        int | None, typer.Option("--episodes", help="lane changes per policy and scenario")
    ] = None,
    seed: Annotated[int | None, typer.Option(help="seed of the held-out scenarios")] = None,
    all_checkpoints: Annotated[
        bool, typer.Option(help="every checkpoint of each run (learning curve)")
    ] = False,
    workers: Annotated[int | None, typer.Option(min=1, help="worker processes")] = None,
    out: Annotated[Path, typer.Option("--out", "-o", help="results folder")] = Path(
        "results/latest"
    ),
    overrides: SetOpt = None,
) -> None:
    """Compare policies on held-out scenarios; metric tables (md/csv/parquet) and plots."""
    from lcpipe.data.remote import resolve_dataset
    from lcpipe.eval.config import EvalConfig
    from lcpipe.eval.evaluate import evaluate_logs, evaluate_policies, resolve_policies
    from lcpipe.eval.tables import rich_table

    extra = list(overrides or [])
    if lane_changes is not None:
        extra.append(f"lane_changes={lane_changes}")
    if seed is not None:
        extra.append(f"seed={seed}")
    cfg = config.load(EvalConfig, config_path, extra)
    if logs:
        result = evaluate_logs([resolve_dataset(d) for d in logs], cfg, out)
    else:
        names = [b for b in baselines.split(",") if b.strip()]
        policies = resolve_policies(targets or [], names, all_checkpoints=all_checkpoints)
        if not policies:
            raise typer.BadParameter("nothing to evaluate: give runs/checkpoints or --baselines")
        with _progress() as bar:
            total = len(policies) * len(cfg.scenarios)
            task = bar.add_task("evaluating", total=total, lane_changes="")

            def on_progress(what: str) -> None:
                bar.update(task, advance=1, lane_changes=what)

            result = evaluate_policies(
                policies, cfg, out, cfg_path=config_path, workers=workers, progress=on_progress
            )
    out_console.print(rich_table(result.summary))
    for name, path in result.files.items():
        out_console.print(f"{name}: {path}")


@app.command()
@user_errors
def pipeline(
    config_path: Annotated[
        Path, typer.Option("--config", "-c", help="pipeline TOML (configs/quickstart.toml)")
    ] = Path("configs/quickstart.toml"),
    workers: Annotated[int | None, typer.Option(min=1, help="worker processes")] = None,
    overrides: SetOpt = None,
) -> None:
    """Simulate → train from the logs → evaluate against the baselines, in one command."""
    from lcpipe.eval.tables import rich_table
    from lcpipe.pipeline import run_pipeline

    def say(text: str) -> None:
        console.print(text, highlight=False)

    out = run_pipeline(config_path, overrides or [], workers=workers, say=say)
    result = out["result"]
    out_console.print(rich_table(result.summary))
    out_console.print(f"dataset: {out['dataset']}\nrun: {out['run']}\nresults: {out['results']}")
    for name, path in result.files.items():
        out_console.print(f"{name}: {path}")


def _policy_factory(policy: str) -> Any:
    """A picklable behaviour-policy factory: a baseline, or a trained checkpoint."""
    from lcpipe.sim.runner import baseline_policy

    if policy in ("pd", "quintic"):
        return baseline_policy
    from lcpipe.rl.policy import checkpoint_policy_factory

    return checkpoint_policy_factory(Path(policy), noise=True)  # --explore-noise applies


def _progress() -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[lane_changes]}"),
        TimeRemainingColumn(),
        console=console,
        transient=False,
        disable=not sys.stderr.isatty(),
    )


def main() -> None:  # pragma: no cover - console entry point
    app()
