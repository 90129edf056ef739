"""Metric tables: one row per policy x scenario (or per checkpoint) as terminal, Markdown, CSV and
Parquet.

Rows are columnar (a mapping of equal-length arrays, as :func:`lcpipe.eval.metrics.summarize`
returns) or a sequence of row mappings. Column names follow one convention: a rate or mean
``<name>`` (``completion_rate``, ``R_mean``, ``duration_s_mean``) has its bootstrap interval in
``<name>_ci_lo`` and ``<name>_ci_hi``; percentiles end in ``_p95``; counts start with ``n_``;
units end the name (``_s``, ``_mps2``, ``_mps3``, ``_radps``, ``_m``). CSV and Parquet hold every
column as a plain string, int64, float64 or bool column, so stock pyarrow (or pandas, or polars)
reads them; the terminal and Markdown tables show a chosen subset, with the interval beside each
value as ``value [lo, hi]``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.csv as pa_csv
import pyarrow.parquet as pq
from rich.console import Console
from rich.markup import escape
from rich.table import Table
from rich.text import Text

from lcpipe.errors import DataFormatError


@dataclasses.dataclass(frozen=True)
class Column:
    """A displayed column: the data column, its header, and how to format it."""

    key: str
    header: str
    fmt: str = "{:.2f}"  # "pct" shows a rate in percent; "int" and "text" as they are


#: Default display of a policy x scenario summary.
SUMMARY_COLUMNS: tuple[Column, ...] = (
    Column("policy", "policy", "text"),
    Column("scenario", "scenario", "text"),
    Column("n_attempted", "n", "int"),
    Column("completion_rate", "completed %", "pct"),
    Column("collision_rate", "collided %", "pct"),
    Column("abort_rate", "aborted %", "pct"),
    Column("truncation_rate", "truncated %", "pct"),
    Column("completed_within_5s_rate", "within 5 s %", "pct"),
    Column("duration_s_mean", "duration [s]", "{:.2f}"),
    Column("duration_s_p95", "p95 [s]", "{:.2f}"),
    Column("R_mean", "R", "{:.2f}"),
    Column("peak_lat_accel_mps2_mean", "peak a_lat [m/s²]", "{:.2f}"),
    Column("peak_lat_jerk_mps3_mean", "peak jerk [m/s³]", "{:.2f}"),
    Column("peak_yaw_rate_radps_mean", "peak yaw rate [rad/s]", "{:.3f}"),
    Column("iso11270_comfort_rate", "ISO comfort %", "pct"),
)

#: Default display of the return and its components (paper eq. 6).
REWARD_COLUMNS: tuple[Column, ...] = (
    Column("policy", "policy", "text"),
    Column("scenario", "scenario", "text"),
    Column("n_completed", "n completed", "int"),
    Column("R_mean", "R", "{:.2f}"),
    Column("R_acce_mean", "R_acce", "{:.2f}"),
    Column("R_rate_mean", "R_rate", "{:.2f}"),
    Column("R_time_mean", "R_time", "{:.2f}"),
    Column("rms_lat_accel_mps2_mean", "rms a_lat [m/s²]", "{:.2f}"),
    Column("lateral_overshoot_m_mean", "overshoot [m]", "{:.3f}"),
)

#: Default display of a learning curve (metric against checkpoint step).
LEARNING_CURVE_COLUMNS: tuple[Column, ...] = (
    Column("checkpoint_step", "step", "int"),
    Column("policy", "policy", "text"),
    Column("scenario", "scenario", "text"),
    Column("n_attempted", "n", "int"),
    Column("completion_rate", "completed %", "pct"),
    Column("collision_rate", "collided %", "pct"),
    Column("duration_s_mean", "duration [s]", "{:.2f}"),
    Column("R_mean", "R", "{:.2f}"),
    Column("peak_lat_accel_mps2_mean", "peak a_lat [m/s²]", "{:.2f}"),
    Column("iso11270_comfort_rate", "ISO comfort %", "pct"),
)


def as_table(rows: Any) -> dict[str, np.ndarray]:
    """Columnar form of ``rows``: a mapping of arrays, a sequence of row mappings, or a Table."""
    if hasattr(rows, "column_names") and hasattr(rows, "column"):
        return {n: _numpy_column(rows.column(n)) for n in rows.column_names}
    if isinstance(rows, Mapping):
        cols = {str(k): np.asarray(v) for k, v in rows.items()}
    elif isinstance(rows, Sequence) and not isinstance(rows, (str, bytes)):
        if not rows:
            return {}
        names = list(rows[0])
        for i, r in enumerate(rows):
            if list(r) != names:
                raise DataFormatError(f"table row {i} has columns {list(r)}, row 0 has {names}")
        cols = {n: np.asarray([r[n] for r in rows]) for n in names}
    else:
        raise DataFormatError(f"cannot make a table from {type(rows).__name__}")
    lengths = {len(v) for v in cols.values()}
    if len(lengths) > 1:
        raise DataFormatError(f"table columns have different lengths: {sorted(lengths)}")
    return cols


def _numpy_column(chunked: Any) -> np.ndarray:
    arr = chunked.to_numpy(zero_copy_only=False) if hasattr(chunked, "to_numpy") else chunked
    arr = np.asarray(arr)
    if arr.dtype == object:
        arr = arr.astype(str)
    return arr


def _n(cols: Mapping[str, np.ndarray]) -> int:
    return len(next(iter(cols.values()))) if cols else 0


def _fmt_value(value: Any, fmt: str) -> str:
    if fmt == "text":
        return str(value)
    if fmt == "int":
        return str(int(value))
    v = float(value)
    if not np.isfinite(v):
        return "–"
    return f"{100 * v:.1f}" if fmt == "pct" else fmt.format(v)


def format_cell(cols: Mapping[str, np.ndarray], column: Column, i: int, sep: str = " ") -> str:
    """The displayed text of row ``i`` in ``column``: value, and ``[lo, hi]`` where present."""
    text = _fmt_value(cols[column.key][i], column.fmt)
    lo, hi = f"{column.key}_ci_lo", f"{column.key}_ci_hi"
    if lo in cols and hi in cols and text != "–":
        lo_t, hi_t = _fmt_value(cols[lo][i], column.fmt), _fmt_value(cols[hi][i], column.fmt)
        if lo_t != "–":
            text += f"{sep}[{lo_t}, {hi_t}]"
    return text


def _display(cols: Mapping[str, np.ndarray], columns: Sequence[Column] | None) -> list[Column]:
    chosen = list(columns) if columns is not None else list(SUMMARY_COLUMNS)
    return [c for c in chosen if c.key in cols]


def rich_table(
    rows: Any, *, columns: Sequence[Column] | None = None, title: str | None = None
) -> Table:
    """A ``rich`` table of the chosen columns (default :data:`SUMMARY_COLUMNS`) present in rows.

    Intervals go on a second line of each cell, dimmed; text is never read as rich markup.
    """
    cols = as_table(rows)
    shown = _display(cols, columns)
    table = Table(title=escape(title) if title else None)
    for c in shown:
        table.add_column(escape(c.header), justify="left" if c.fmt == "text" else "right")
    for i in range(_n(cols)):
        cells = []
        for c in shown:
            value, _, ci = format_cell(cols, c, i, sep="\n").partition("\n")
            cell = Text(value)
            if ci:
                cell.append("\n" + ci, style="dim")
            cells.append(cell)
        table.add_row(*cells)
    return table


def to_text(
    rows: Any,
    *,
    columns: Sequence[Column] | None = None,
    title: str | None = None,
    width: int = 200,
) -> str:
    """The rich table rendered to plain text (no colour codes), ``width`` characters wide."""
    console = Console(width=width, record=True, color_system=None, file=_NullFile())
    console.print(rich_table(rows, columns=columns, title=title))
    return console.export_text()


class _NullFile:
    def write(self, text: str) -> int:
        return len(text)

    def flush(self) -> None:
        pass


def to_markdown(rows: Any, *, columns: Sequence[Column] | None = None) -> str:
    """A GitHub-flavoured Markdown table of the chosen columns present in rows."""
    cols = as_table(rows)
    shown = _display(cols, columns)

    def esc(text: str) -> str:
        return text.replace("|", "\\|")

    lines = [
        "| " + " | ".join(esc(c.header) for c in shown) + " |",
        "| " + " | ".join(":---" if c.fmt == "text" else "---:" for c in shown) + " |",
    ]
    for i in range(_n(cols)):
        lines.append("| " + " | ".join(esc(format_cell(cols, c, i)) for c in shown) + " |")
    return "\n".join(lines) + "\n"


def to_arrow(rows: Any) -> pa.Table:
    """Every column as a plain Arrow column (string, int64, uint64, float64 or bool)."""
    cols = as_table(rows)
    arrays = {}
    for name, v in cols.items():
        if v.dtype.kind in "US":
            arrays[name] = pa.array(v.astype(str).tolist(), type=pa.string())
        elif v.dtype.kind == "b":
            arrays[name] = pa.array(v, type=pa.bool_())
        elif v.dtype.kind == "i":
            arrays[name] = pa.array(v.astype(np.int64), type=pa.int64())
        elif v.dtype.kind == "u":
            arrays[name] = pa.array(v.astype(np.uint64), type=pa.uint64())
        elif v.dtype.kind == "f":
            arrays[name] = pa.array(v.astype(np.float64), type=pa.float64())
        else:
            raise DataFormatError(f"table column {name!r} has unsupported dtype {v.dtype}")
    return pa.table(arrays)


def write_csv(rows: Any, path: str | Path) -> Path:
    """Write every column to a CSV file with a header row; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    pa_csv.write_csv(to_arrow(rows), path)
    return path


def write_parquet(rows: Any, path: str | Path) -> Path:
    """Write every column to a Parquet file (plain columns, zstd); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(to_arrow(rows), path, compression="zstd")
    return path


def read_parquet(path: str | Path) -> dict[str, np.ndarray]:
    """Read a table written by :func:`write_parquet` back into numpy columns."""
    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowInvalid) as exc:
        raise DataFormatError(f"{path}: not a readable Parquet table ({exc})") from None
    return as_table(table)


def write_tables(
    rows: Any,
    out_dir: str | Path,
    stem: str,
    *,
    columns: Sequence[Column] | None = None,
) -> dict[str, Path]:
    """Write ``<stem>.md``, ``<stem>.csv`` and ``<stem>.parquet`` into ``out_dir``; their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    md = out / f"{stem}.md"
    md.write_text(to_markdown(rows, columns=columns), encoding="utf-8")
    return {
        "md": md,
        "csv": write_csv(rows, out / f"{stem}.csv"),
        "parquet": write_parquet(rows, out / f"{stem}.parquet"),
    }


def learning_curve(
    summaries: Mapping[int, Any] | Sequence[tuple[int, Any]],
) -> dict[str, np.ndarray]:
    """Stack summaries of several checkpoints into one table with a ``checkpoint_step`` column.

    ``summaries`` maps a checkpoint's training step to its :func:`~lcpipe.eval.metrics.summarize`
    output (or is a sequence of (step, summary) pairs). Rows are ordered by policy, scenario and
    step; every summary must have the same columns.
    """
    items = list(summaries.items()) if isinstance(summaries, Mapping) else list(summaries)
    if not items:
        return {"checkpoint_step": np.zeros(0, dtype=np.int64)}
    tables = [(int(step), as_table(s)) for step, s in items]
    names = list(tables[0][1])
    for step, t in tables:
        if list(t) != names:
            raise DataFormatError(f"learning curve: summary of step {step} has other columns")
    out: dict[str, np.ndarray] = {
        "checkpoint_step": np.concatenate(
            [np.full(_n(t), step, dtype=np.int64) for step, t in tables]
        )
    }
    for n in names:
        out[n] = np.concatenate([t[n] for _, t in tables])
    keys = [out["checkpoint_step"]]
    for label in ("scenario", "policy"):
        if label in out:
            keys.append(out[label].astype(str))
    order = np.lexsort(keys)
    return {k: v[order] for k, v in out.items()}
