"""Evaluation stage: lane-change metrics from logged agent rows, summary tables and plots.

:mod:`~lcpipe.eval.metrics` (per-episode metrics, per policy x scenario summary with bootstrap
intervals), :mod:`~lcpipe.eval.tables` (terminal, Markdown, CSV, Parquet),
:mod:`~lcpipe.eval.plots` (PNG figures; imports matplotlib, so it is not imported here) and
:mod:`~lcpipe.eval.synthetic` (agent rows of known lane changes for tests).
"""

from lcpipe.data.episodes import OUTCOMES
from lcpipe.eval.config import MetricsConfig
from lcpipe.eval.metrics import (
    concat_columns,
    episode_metrics,
    lateral_signals,
    summarize,
    with_labels,
)

__all__ = [
    "OUTCOMES",
    "MetricsConfig",
    "concat_columns",
    "episode_metrics",
    "lateral_signals",
    "summarize",
    "with_labels",
]
