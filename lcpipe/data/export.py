"""Export a dataset as Parquet tables for pandas / polars / DuckDB users.

``export_parquet(dataset, out)`` writes, into the folder ``out``:

* ``traffic.parquet``, ``agents.parquet``, ``events.parquet``: every row of the topic, its
  fields as columns with the format's own types (see ``datasets/README.md``), plus ``step``,
  ``time_s`` and ``shard`` (the shard's index in the manifest); agents also ``is_eval`` (the
  manifest's train/eval split), events also ``kind_name``;
* ``episodes.parquet``: one row per episode (``lcpipe.data.episodes.EPISODE_COLUMNS``: outcome,
  duration, returns, …) plus ``shard`` and ``is_eval``;
* ``export.json``: the dataset id, name, version, split and the row count of each table.

Shards are streamed one at a time (one Parquet row group per shard and table), so memory holds
one shard's columns, never the dataset's. Each file's schema metadata carries ``lcpipe.dataset_id``
and each field's doc (with its unit) as field metadata.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from lcpipe.config import flatten_dotted
from lcpipe.errors import DatasetError

from .dataset import load_manifest
from .episodes import EPISODE_COLUMNS, episode_table
from .reader import read_shard
from .schemas import TOPICS, EventKind

TABLES: tuple[str, ...] = ("traffic", "agents", "events", "episodes")
_STEP_DOCS = {
    "step": "simulation step number",
    "time_s": "simulated time of the step [s]",
    "shard": "index of the shard in the dataset manifest",
    "is_eval": "in the manifest's eval split (by episode)",
    "kind_name": "EventKind name",
}


def _schema(table: str, dataset_id: str) -> pa.Schema:
    fields: list[pa.Field] = []
    if table == "episodes":
        types = {
            "episode_id": pa.uint64(),
            "world": pa.uint32(),
            "vehicle_id": pa.uint64(),
            "kind": pa.uint32(),
            "origin_lane": pa.int32(),
            "target_lane": pa.int32(),
            "start_step": pa.uint64(),
            "end_step": pa.uint64(),
            "rows": pa.int64(),
            "actions": pa.int64(),
            "outcome": pa.string(),
            "partial": pa.bool_(),
        }
        for name, doc in EPISODE_COLUMNS.items():
            fields.append(pa.field(name, types.get(name, pa.float64()), metadata={"doc": doc}))
        extra = ("shard", "is_eval")
    else:
        spec = TOPICS[f"/{table}"]
        for f in spec.columns:
            fields.append(pa.field(f.name, pa.from_numpy_dtype(f.dtype), metadata={"doc": f.doc}))
        fields.append(pa.field("step", pa.uint64(), metadata={"doc": _STEP_DOCS["step"]}))
        fields.append(pa.field("time_s", pa.float64(), metadata={"doc": _STEP_DOCS["time_s"]}))
        extra = ("shard", "is_eval") if table == "agents" else ("shard",)
        if table == "events":
            extra = ("shard", "kind_name")
    types_extra = {"shard": pa.uint32(), "is_eval": pa.bool_(), "kind_name": pa.string()}
    for name in extra:
        fields.append(pa.field(name, types_extra[name], metadata={"doc": _STEP_DOCS[name]}))
    return pa.schema(fields, metadata={"lcpipe.dataset_id": dataset_id, "lcpipe.table": table})


_EVENT_NAMES = np.array(["" for _ in range(max(int(k) for k in EventKind) + 1)], dtype=object)
for _k in EventKind:
    _EVENT_NAMES[int(_k)] = _k.name


def _event_names(kinds: np.ndarray) -> np.ndarray:
    kinds = np.asarray(kinds, dtype=np.int64)
    known = (kinds >= 0) & (kinds < len(_EVENT_NAMES))
    out = np.full(len(kinds), "", dtype=object)
    out[known] = _EVENT_NAMES[kinds[known]]
    return out


def episodes_markdown() -> str:
    """The Markdown table of ``episodes.parquet``'s columns (in ``datasets/README.md``)."""
    schema = _schema("episodes", "")
    lines = ["| column | type | meaning [unit] |", "|---|---|---|"]
    for f in schema:
        doc = (f.metadata or {}).get(b"doc", b"").decode().replace("|", "\\|")
        lines.append(f"| `{f.name}` | {f.type} | {doc} |")
    return "\n".join(lines) + "\n"


def export_parquet(
    path: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    tables: Sequence[str] = TABLES,
    overwrite: bool = False,
    compression: str = "zstd",
) -> dict[str, Any]:
    """Write the dataset ``path`` as Parquet tables into the folder ``out`` (see the module
    docstring); returns what ``export.json`` records."""
    folder = Path(path)
    manifest = load_manifest(folder)
    unknown = [t for t in tables if t not in TABLES]
    if unknown:
        raise DatasetError(f"export: unknown table(s) {unknown} (tables: {', '.join(TABLES)})")
    out = Path(out)
    files = {t: out / f"{t}.parquet" for t in tables}
    existing = [p for p in files.values() if p.exists()]
    if existing and not overwrite:
        raise DatasetError(f"{existing[0]}: already exists; choose another --out or --overwrite")
    out.mkdir(parents=True, exist_ok=True)
    dt = float(flatten_dotted(manifest.config).get("run.dt_s", 0.1))
    schemas = {t: _schema(t, manifest.dataset_id) for t in tables}
    tmp = {t: p.with_name(p.name + ".tmp") for t, p in files.items()}
    writers = {t: pq.ParquetWriter(tmp[t], schemas[t], compression=compression) for t in tables}
    rows = dict.fromkeys(tables, 0)
    topics = [f"/{t}" for t in tables if t != "episodes"]
    if "episodes" in tables and "/agents" not in topics:
        topics.append("/agents")
    try:
        for s in manifest.shards:
            data = read_shard(folder / s.file, topics)
            for t in tables:
                if t == "episodes":
                    cols: dict[str, Any] = dict(episode_table(data.columns["/agents"], dt))
                    ids = cols["episode_id"]
                else:
                    cols = dict(data.columns[f"/{t}"])
                    ids = cols.get("episode_id")
                n = len(next(iter(cols.values())))
                cols["shard"] = np.full(n, s.shard_index, dtype=np.uint32)
                if "is_eval" in schemas[t].names:
                    cols["is_eval"] = (
                        manifest.is_eval_entry(s, ids) if n else np.zeros(0, dtype=bool)
                    )
                if t == "events":
                    cols["kind_name"] = _event_names(cols["kind"])
                batch = pa.table(
                    {f.name: pa.array(cols[f.name], type=f.type) for f in schemas[t]},
                    schema=schemas[t],
                )
                writers[t].write_table(batch)
                rows[t] += n
            del data
    except BaseException:
        for w in writers.values():
            w.close()
        for p in tmp.values():
            p.unlink(missing_ok=True)
        raise
    for w in writers.values():
        w.close()
    for t in tables:
        os.replace(tmp[t], files[t])
    record = {
        "dataset_id": manifest.dataset_id,
        "name": manifest.name,
        "version": manifest.version,
        "eval_fraction": manifest.eval_fraction,
        "split_rule": manifest.split_rule,
        "shards": len(manifest.shards),
        "tables": {t: {"file": files[t].name, "rows": rows[t]} for t in tables},
    }
    (out / "export.json").write_text(json.dumps(record, indent=2) + "\n")
    return record


__all__ = ["TABLES", "episodes_markdown", "export_parquet"]
