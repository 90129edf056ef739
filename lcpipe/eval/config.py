"""Settings of the evaluation metrics, declared with the config machinery of :mod:`lcpipe.config`.

:class:`MetricsConfig` is meant to be embedded as a table (``[metrics]``) in the evaluation config;
every function of :mod:`lcpipe.eval.metrics` takes it, with these defaults when omitted.
"""

from __future__ import annotations

import dataclasses

from lcpipe.config import param


@dataclasses.dataclass(frozen=True)
class MetricsConfig:
    """Comfort thresholds, manoeuvre time limit and bootstrap settings of the evaluation."""

    jerk_window_s: float = param(
        0.5,
        "centred moving-average window applied to the lateral acceleration before it is "
        "differentiated into lateral jerk (the half-second average of UNECE R79) [s]",
        lo=0.0,
        hi=10.0,
    )
    comfort_lat_accel_max_mps2: float = param(
        3.0, "ISO 11270 comfort: peak |lateral acceleration| at most this [m/s^2]", lo=0.0
    )
    comfort_lat_jerk_max_mps3: float = param(
        5.0, "ISO 11270 comfort: peak |lateral jerk| at most this [m/s^3]", lo=0.0
    )
    lane_change_time_max_s: float = param(
        5.0, "UNECE R79: a lane change is to be completed within this time [s]", lo=0.0
    )
    bootstrap_resamples: int = param(
        2000, "bootstrap resamples per policy x scenario for the confidence intervals", lo=1
    )
    bootstrap_seed: int = param(0, "seed of the bootstrap resampling", lo=0)
    ci_level: float = param(0.95, "coverage of the percentile bootstrap interval", lo=0.5, hi=0.999)


@dataclasses.dataclass(frozen=True)
class EvalScenario:
    """One held-out scenario: the base scenario with dotted overrides."""

    name: str = param("paper", "scenario name used in tables and plots")
    overrides: tuple[str, ...] = param((), "dotted KEY=VALUE overrides of the base scenario")


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """What ``lcpipe evaluate`` runs: held-out scenarios, how many lane changes, which seeds."""

    base_scenario: str = param(
        "../paper.toml", "scenario TOML the scenarios modify (relative to this file)"
    )
    scenarios: tuple[EvalScenario, ...] = param(
        (EvalScenario(),), "held-out scenarios; every policy runs each on the same seeds"
    )
    lane_changes: int = param(200, "lane changes per policy and scenario", lo=1)
    seed: int = param(
        1_000_003, "base seed of the held-out runs (keep it apart from training seeds)", lo=0
    )
    shards: int = param(2, "shards per policy and scenario (run in parallel)", lo=1)
    worlds: int = param(16, "worlds per shard", lo=1)
    metrics: MetricsConfig = MetricsConfig()
