"""Tables: terminal, Markdown, CSV and Parquet, read back with stock pyarrow."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.csv as pa_csv
import pyarrow.parquet as pq
import pytest

from lcpipe.errors import DataFormatError
from lcpipe.eval.metrics import concat_columns, episode_metrics, summarize, with_labels
from lcpipe.eval.synthetic import quintic_lane_change
from lcpipe.eval.tables import (
    LEARNING_CURVE_COLUMNS,
    REWARD_COLUMNS,
    as_table,
    learning_curve,
    read_parquet,
    rich_table,
    to_markdown,
    to_text,
    write_tables,
)


@pytest.fixture
def summary(outcome_rows: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    pd = with_labels(episode_metrics(outcome_rows), policy="pd", scenario="paper")
    quick = concat_columns([quintic_lane_change(T, episode_id=i) for i, T in enumerate((3, 4, 5))])
    rl = with_labels(episode_metrics(quick), policy="rl|v2", scenario="paper")
    return summarize(concat_columns([pd, rl]))


def test_parquet_round_trip_with_plain_pyarrow(summary: dict, tmp_path: Path) -> None:
    paths = write_tables(summary, tmp_path, "summary")
    table = pq.read_table(paths["parquet"])
    assert table.column_names == list(summary)
    assert str(table.schema.field("policy").type) == "string"
    assert str(table.schema.field("n_attempted").type) == "int64"
    assert str(table.schema.field("completion_rate_ci_lo").type) == "double"
    assert table.column("policy").to_pylist() == ["pd", "rl|v2"]
    np.testing.assert_array_equal(table.column("R_mean").to_numpy(), summary["R_mean"])
    back = read_parquet(paths["parquet"])
    for k, v in summary.items():
        np.testing.assert_array_equal(back[k], v, err_msg=k)


def test_csv_has_every_column(summary: dict, tmp_path: Path) -> None:
    paths = write_tables(summary, tmp_path, "summary")
    table = pa_csv.read_csv(paths["csv"])
    assert table.column_names == list(summary)
    np.testing.assert_allclose(table.column("completion_rate").to_numpy(), [0.25, 1.0])


def test_markdown_and_terminal(summary: dict, tmp_path: Path) -> None:
    md = to_markdown(summary)
    lines = md.strip().splitlines()
    assert len(lines) == 4
    assert lines[0].startswith("| policy | scenario | n | completed %")
    assert "rl\\|v2" in lines[3]  # pipes escaped
    assert "25.0 [" in lines[2]  # value with its interval
    text = to_text(summary)
    assert "pd" in text and "completed %" in text
    assert "\x1b[" not in text
    assert rich_table(summary, columns=REWARD_COLUMNS).row_count == 2
    write_tables(summary, tmp_path, "summary")
    assert (tmp_path / "summary.md").read_text() == md


def test_learning_curve_table(summary: dict, tmp_path: Path) -> None:
    curve = learning_curve({2000: summary, 1000: summary})
    assert next(iter(curve)) == "checkpoint_step"
    assert curve["checkpoint_step"].tolist() == [1000, 2000, 1000, 2000]
    assert curve["policy"].tolist() == ["pd", "pd", "rl|v2", "rl|v2"]
    md = to_markdown(curve, columns=LEARNING_CURVE_COLUMNS)
    assert md.splitlines()[0].startswith("| step | policy |")
    back = read_parquet(write_tables(curve, tmp_path, "curve")["parquet"])
    assert back["checkpoint_step"].tolist() == [1000, 2000, 1000, 2000]


def test_row_list_input_and_errors() -> None:
    cols = as_table([{"policy": "a", "x": 1.0}, {"policy": "b", "x": 2.0}])
    assert cols["x"].tolist() == [1.0, 2.0]
    with pytest.raises(DataFormatError):
        as_table([{"policy": "a"}, {"x": 1.0}])
    with pytest.raises(DataFormatError):
        as_table({"a": [1, 2], "b": [1]})
