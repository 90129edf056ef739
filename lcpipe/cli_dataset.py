"""``lcpipe dataset …``: inspect, check, repair, combine, re-split, export and share datasets.

Each command parses its options and calls one library function of ``lcpipe.data`` that returns
data; library errors become a one-line ``error: …`` and exit code 1 (``user_errors``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from lcpipe.cli_common import console, out_console, user_errors
from lcpipe.errors import DatasetError

dataset_app = typer.Typer(
    help="Datasets: info, verify, recover, merge, split, export, pull, push.",
    no_args_is_help=True,
)

DatasetArg = Annotated[Path, typer.Argument(help="dataset folder (holding manifest.json)")]


def _echo_json(data: Any) -> None:
    typer.echo(json.dumps(data, indent=2, default=str))


def _mb(n: int) -> str:
    return f"{n / 1e6:,.2f} MB"


@dataset_app.command("info")
@user_errors
def info(
    dataset: DatasetArg,
    diff: Annotated[
        Path | None, typer.Option("--diff", help="another dataset: show what differs")
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
    quick: Annotated[
        bool, typer.Option("--quick", help="the manifest only (no distinct-vehicle count)")
    ] = False,
) -> None:
    """What a dataset holds: steps, vehicles, lane changes by outcome, episodes, config, sizes."""
    from lcpipe.data.inspect import dataset_info, diff_info

    if diff is not None:
        d = diff_info(dataset, diff)
        if as_json:
            _echo_json(d)
            return
        if not d["fields"] and not d["config"]:
            out_console.print(f"{dataset} and {diff}: same config and contents")
            return
        table = Table(title=f"{dataset} vs {diff}")
        for col in ("key", str(dataset), str(diff)):
            table.add_column(col, overflow="fold")
        for key, (a, b) in d["fields"].items():
            table.add_row(key, str(a), str(b))
        for key, a, b in d["config"]:
            table.add_row(f"config.{key}", json.dumps(a), json.dumps(b))
        out_console.print(table)
        if d["same_config"]:
            out_console.print("configs: identical")
        return
    i = dataset_info(dataset, read_shards=not quick)
    if as_json:
        _echo_json(i)
        return
    table = Table(title=f"dataset {i['name']} version {i['version']}", show_header=False)
    table.add_column("quantity")
    table.add_column("value", overflow="fold")
    row = table.add_row
    row("path", i["path"])
    row("dataset id", i["dataset_id"])
    row("format version", f"{i['format_version']} (lcpipe {i['lcpipe_version']})")
    row("created", i["created"])
    for d in i["derived_from"]:
        row("derived from", f"{d['how']}: {d['name']} {d['version']} ({d['dataset_id'][:12]})")
    row("behaviour policy", i["behaviour_policy"])
    row("seeds", ", ".join(map(str, i["seeds"])) or "-")
    row("shards", f"{i['shards']} ({_mb(i['size_bytes'])})")
    row("steps", f"{i['steps']:,}")
    row(
        "simulated time",
        f"{i['simulated_time_s']:,.1f} s (summed over shards) x {i['worlds_per_shard']} "
        f"worlds = {i['world_time_s']:,.1f} s of traffic",
    )
    vehicles = "-" if i["vehicles"] is None else f"{i['vehicles']:,} distinct"
    row("vehicles", f"{i['vehicle_steps']:,} vehicle-steps, {vehicles}")
    split = i["episodes_by_split"]
    row(
        "episodes",
        f"{i['episodes']:,} (train {split['train']:,}, eval {split['eval']:,}; "
        f"eval_fraction {i['eval_fraction']})",
    )
    for name, n in i["lane_changes"].items():
        if name != "partial" or n:
            row(f"lane changes {name}", f"{n:,}")
    row("returns after abort", f"{i['returns_after_abort']:,}")
    for topic, n in i["rows"].items():
        row(f"rows {topic}", f"{n:,}")
    if i["recovered_shards"]:
        row("recovered shards", ", ".join(i["recovered_shards"]))
        row("partial episodes", f"{i['partial_episodes']:,}")
    for c in i["configs"]:
        label = f"config {c['config_hash'][:12]}"
        extra = ""
        if "differs_from_first" in c:
            extra = "; " + ", ".join(f"{k}={v}" for k, v in c["differs_from_first"].items())
        row(label, f"{c['shards']} shard(s){extra}")
    for key, value in i["config"].items():
        row(f"  {key}", json.dumps(value))
    out_console.print(table)


@dataset_app.command("verify")
@user_errors
def verify(dataset: DatasetArg) -> None:
    """Check every shard's sha256 and MCAP structure (chunk CRCs, counts) against the manifest."""
    from lcpipe.data.dataset import load_manifest, verify_dataset

    manifest = load_manifest(dataset)  # a clear error for a missing or bad manifest
    problems = verify_dataset(dataset)
    if problems:
        for p in problems:
            console.print(f"[bold red]problem:[/] {p}", highlight=False, soft_wrap=True)
        console.print(
            f"{dataset}: {len(problems)} problem(s) in {len(manifest.shards)} shard(s); "
            "`lcpipe dataset recover` rewrites damaged shards from their intact chunks",
            highlight=False,
            soft_wrap=True,
        )
        raise typer.Exit(1)
    totals = manifest.totals()
    messages = sum(sum(s.messages.values()) for s in manifest.shards)
    out_console.print(
        f"OK: {dataset}: {totals['shards']} shard(s), {messages:,} messages, "
        f"{totals['steps']:,} steps, {totals['episodes']:,} episodes, "
        f"{_mb(totals['size_bytes'])}; sha256 and MCAP structure verified "
        f"(dataset id {manifest.dataset_id[:12]})",
        highlight=False,
        soft_wrap=True,
    )


@dataset_app.command("recover")
@user_errors
def recover(
    target: Annotated[Path, typer.Argument(help="dataset folder, or one shard file")],
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="for a shard outside a dataset")
    ] = None,
    keep_original: Annotated[
        bool, typer.Option(help="keep each damaged file as <name>.orig")
    ] = True,
) -> None:
    """Rewrite truncated/corrupt/unfinished shards from their intact chunks; update the manifest."""
    from lcpipe.data.recover import recover as recover_fn

    reports = recover_fn(target, out=out, keep_original=keep_original)
    if not reports:
        out_console.print(f"{target}: nothing to recover (every shard matches the manifest)")
        return
    for r in reports:
        if r.action == "intact":
            out_console.print(f"{r.path}: intact (matches the manifest)", highlight=False)
        else:
            out_console.print(r.line(), highlight=False, soft_wrap=True)
            if r.partial_episodes:
                ids = ", ".join(map(str, r.partial_episodes))
                out_console.print(f"  partial episodes: {ids}", highlight=False, soft_wrap=True)


@dataset_app.command("merge")
@user_errors
def merge(
    inputs: Annotated[list[Path], typer.Argument(help="datasets to merge, in order")],
    out: Annotated[Path, typer.Option("--out", "-o", help="the new dataset folder")],
    name: Annotated[str | None, typer.Option(help="dataset name (default: the folder's)")] = None,
    version: Annotated[str, typer.Option(help="dataset version")] = "1",
    eval_fraction: Annotated[
        float | None,
        typer.Option("--eval-fraction", help="needed when the inputs' eval fractions differ"),
    ] = None,
    overwrite: Annotated[bool, typer.Option(help="replace an existing dataset at --out")] = False,
) -> None:
    """One dataset from several: shards renumbered, each keeps its split, config and provenance."""
    from lcpipe.data.merge import merge_datasets

    r = merge_datasets(
        inputs, out, name=name, version=version, eval_fraction=eval_fraction, overwrite=overwrite
    )
    for d in r.duplicates:
        out_console.print(f"skipped {d}: the same shard (sha256) is already in", highlight=False)
    totals = r.manifest.totals()
    configs = f", {r.configs} different configs" if r.configs > 1 else ""
    out_console.print(
        f"{r.out}: merged {len(inputs)} datasets into {r.shards_taken} shard(s), "
        f"{totals['steps']:,} steps, {totals['episodes']:,} episodes{configs} "
        f"(dataset id {r.manifest.dataset_id[:12]})",
        highlight=False,
        soft_wrap=True,
    )


@dataset_app.command("split")
@user_errors
def split(
    dataset: DatasetArg,
    eval_fraction: Annotated[
        float, typer.Option("--eval-fraction", help="fraction of episodes held out for eval")
    ],
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="the new dataset version's folder")
    ] = None,
    name: Annotated[str | None, typer.Option(help="name (default: the source's)")] = None,
    version: Annotated[str | None, typer.Option(help="version (default: the next)")] = None,
    overwrite: Annotated[bool, typer.Option(help="replace an existing dataset at --out")] = False,
) -> None:
    """A new dataset version split by episode with another eval fraction (never in place)."""
    from lcpipe.data.merge import split_dataset

    r = split_dataset(dataset, eval_fraction, out, name=name, version=version, overwrite=overwrite)
    out_console.print(
        f"{r.out}: {r.manifest.name} version {r.manifest.version}, eval_fraction "
        f"{r.manifest.eval_fraction}: {r.episodes['train']:,} train / {r.episodes['eval']:,} "
        f"eval episodes (dataset id {r.manifest.dataset_id[:12]})",
        highlight=False,
        soft_wrap=True,
    )


@dataset_app.command("export")
@user_errors
def export(
    dataset: DatasetArg,
    out: Annotated[Path, typer.Option("--out", "-o", help="folder for the tables")],
    fmt: Annotated[str, typer.Option("--format", help="output format: parquet")] = "parquet",
    tables: Annotated[
        str, typer.Option(help="comma-separated: traffic,agents,events,episodes")
    ] = "traffic,agents,events,episodes",
    overwrite: Annotated[bool, typer.Option(help="replace existing tables")] = False,
) -> None:
    """Write the dataset as Parquet tables (steps, agent rows, episodes, events)."""
    from lcpipe.data.export import export_parquet

    if fmt != "parquet":
        raise DatasetError(f"--format {fmt!r}: only parquet is supported")
    names = [t.strip() for t in tables.split(",") if t.strip()]
    record = export_parquet(dataset, out, tables=names, overwrite=overwrite)
    for v in record["tables"].values():
        out_console.print(f"{out / v['file']}: {v['rows']:,} rows", highlight=False)


@dataset_app.command("push")
@user_errors
def push(
    dataset: DatasetArg,
    url: Annotated[str, typer.Argument(help="shared folder, file:// or s3://bucket/prefix")],
) -> None:
    """Upload a dataset: shards first (hash-checked), the manifest last."""
    from lcpipe.data.remote import push as push_fn

    r = push_fn(dataset, url)
    if r.up_to_date:
        out_console.print(f"{url}: already holds this dataset ({r.manifest.dataset_id[:12]})")
        return
    out_console.print(
        f"{url}: pushed {len(r.transferred)} shard(s) ({_mb(r.bytes)}), "
        f"{len(r.skipped)} already there, then the manifest (dataset id "
        f"{r.manifest.dataset_id[:12]})",
        highlight=False,
        soft_wrap=True,
    )


@dataset_app.command("pull")
@user_errors
def pull(
    url: Annotated[str, typer.Argument(help="shared folder, file:// or s3://bucket/prefix")],
    dest: Annotated[Path, typer.Argument(help="local folder to create")],
    overwrite: Annotated[bool, typer.Option(help="replace another dataset at DEST")] = False,
) -> None:
    """Download a dataset, checking every shard's sha256; the manifest is written last."""
    from lcpipe.data.remote import pull as pull_fn

    r = pull_fn(url, dest, overwrite=overwrite)
    out_console.print(
        f"{dest}: pulled {len(r.transferred)} shard(s) ({_mb(r.bytes)}), {len(r.skipped)} "
        f"already there; every sha256 checked (dataset id {r.manifest.dataset_id[:12]})",
        highlight=False,
        soft_wrap=True,
    )


__all__ = ["dataset_app"]
