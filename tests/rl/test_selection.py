"""``checkpoints/best``: the checkpoint after the interval whose lane changes the controller
completed most often (aborts left out), kept across a resume."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

from lcpipe.rl import ArraySource, EpisodeRecord, ReplayBuffer, load_checkpoint, train
from lcpipe.rl.checkpoint import BEST, resolve_checkpoint
from lcpipe.rl.source import Policy

from .conftest import make_config, synthetic_arrays

#: Completed share per 100-step interval (one checkpoint after each): the 3rd is best, the 4th
#: has a higher share but too few lane changes to count, the 5th ties the 3rd on what counts.
PLAN = [
    # (completed, collided, truncated, aborted) lane changes ending in the interval
    (10, 10, 0, 0),  # 0.50
    (30, 5, 5, 0),  # 0.75
    (36, 2, 2, 40),  # 0.90 (aborts do not count against it)
    (10, 0, 0, 0),  # 1.00 but only 10 lane changes: no score
    (18, 1, 1, 0),  # 0.90 again, 20 lane changes: ties, later wins
    (20, 20, 0, 0),  # 0.50
]


class ScriptedEpisodes(ArraySource):
    """Offline arrays, plus the lane-change outcomes of PLAN reported over each interval."""

    def step(self, buffer: ReplayBuffer, policy: Policy) -> Sequence[EpisodeRecord]:
        self.n = getattr(self, "n", 0) + 1
        interval, k = divmod(self.n - 1, 100)
        if interval >= len(PLAN) or k >= 4:
            return ()
        counts = PLAN[interval][k]
        outcome = ("completed", "collided", "truncated", "aborted")[k]
        return [EpisodeRecord(-1.0, -0.5, -0.25, -0.25, outcome)] * counts


def _cfg(steps: int):
    return make_config(steps=steps, checkpoint_interval=100, learning_starts=0)


def test_best_points_at_the_most_completed_interval(tmp_path: Path) -> None:
    run = tmp_path / "run"
    train(_cfg(600), ScriptedEpisodes(synthetic_arrays(500)), run)
    best = resolve_checkpoint(run / "checkpoints" / BEST)
    assert load_checkpoint(best).step == 500
    meta = json.loads((best / "meta.json").read_text())["selection"]
    assert meta["completed_share"] == 0.9 and meta["lane_changes"] == 20
    shares = [
        json.loads((p / "meta.json").read_text())["selection"]["completed_share"]
        for p in sorted((run / "checkpoints").glob("step_*"))
    ]
    assert shares == [0.5, 0.75, 0.9, None, 0.9, 0.5]
    assert load_checkpoint(run).step == 600  # the run folder still means `last`


def test_resume_keeps_the_best_so_far(tmp_path: Path) -> None:
    run = tmp_path / "run"
    train(_cfg(300), ScriptedEpisodes(synthetic_arrays(500)), run)
    resumed = ScriptedEpisodes(synthetic_arrays(500))
    resumed.n = 300  # the source picks up where the first part stopped
    train(_cfg(600), resumed, run, resume=True)
    assert load_checkpoint(run / "checkpoints" / BEST).step == 500


def test_offline_runs_have_no_best(tmp_path: Path) -> None:
    run = tmp_path / "run"
    train(_cfg(200), ArraySource(synthetic_arrays(500)), run)
    assert not (run / "checkpoints" / BEST).exists()
