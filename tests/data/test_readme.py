"""datasets/README.md documents the format the code writes."""

from __future__ import annotations

from pathlib import Path

from lcpipe.data import TOPICS
from lcpipe.data.schemas import schema_markdown

README = Path(__file__).resolve().parents[2] / "datasets" / "README.md"


def test_readme_holds_the_generated_schema_tables():
    text = README.read_text()
    assert schema_markdown().replace("### `", "#### `") in text, (
        "datasets/README.md is out of date: paste lcpipe.data.schemas.schema_markdown() "
        "(headings one level down) into its Topics section"
    )
    for topic in TOPICS:
        assert f"`{topic}`" in text
    for key in ("format_version", "config_hash", "dataset_id", "eval_fraction", "lcpipe.shard"):
        assert key in text
