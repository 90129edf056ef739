"""The training log: one JSON object per line in ``runs/<name>/metrics.jsonl``.

Two kinds of record, told apart by ``kind``:

* ``"update"``, every ``log_interval`` updates: ``step``, ``td_loss``, ``bc_loss`` and
  ``grad_norm`` (means over the interval), ``mean_q`` (mean Q(s, a) of the record's own batch),
  ``noise_std``, ``lr``, ``updates_per_s``, ``buffer_size``;
* ``"episode"``, for every lane change a source reports: ``step``, ``total_reward``,
  ``reward_acce``, ``reward_rate``, ``reward_time`` (paper eq. 6), ``outcome``, ``length_steps``.

The writer is a context manager that flushes every record and always closes the file. On resume,
records after the checkpoint's step are dropped so the log matches the restored state.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict
from pathlib import Path
from types import TracebackType
from typing import Any, TextIO

from lcpipe.rl.source import EpisodeRecord

METRICS_FILE = "metrics.jsonl"


class MetricsWriter:
    """Appends JSONL records; use as ``with MetricsWriter(path) as log: ...``."""

    def __init__(self, path: Path, *, truncate_after: int | None = None) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if truncate_after is not None and self.path.exists():
            kept = [r for r in read_metrics(self.path) if r.get("step", 0) <= truncate_after]
            self.path.write_text("".join(json.dumps(r) + "\n" for r in kept))
        self._fh: TextIO | None = None

    def __enter__(self) -> MetricsWriter:
        self._fh = open(self.path, "a", encoding="utf-8")  # closed in __exit__
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def write(self, record: dict[str, Any]) -> None:
        """Write one record (non-finite floats become null, JSON has no NaN)."""
        if self._fh is None:
            raise RuntimeError("MetricsWriter is not open; use it as a context manager")
        clean = {
            k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in record.items()
        }
        self._fh.write(json.dumps(clean) + "\n")
        self._fh.flush()

    def update(self, step: int, **values: float) -> None:
        """An ``update`` record."""
        self.write({"kind": "update", "step": step, **values})

    def episode(self, step: int, episode: EpisodeRecord) -> None:
        """An ``episode`` record from a source's :class:`EpisodeRecord`."""
        record = asdict(episode)
        extra = record.pop("extra")
        self.write({"kind": "episode", "step": step, **record, **extra})


def read_metrics(path: Path, kind: str | None = None) -> list[dict[str, Any]]:
    """All records of ``path`` (or only those of ``kind``); a torn last line is skipped."""
    records = []
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue
            if kind is None or rec.get("kind") == kind:
                records.append(rec)
    return records
