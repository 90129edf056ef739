"""Which checkpoint of an online run to hand on: ``checkpoints/best`` beside ``checkpoints/last``.

Online Q-learning does not improve monotonically: with the simulator in the loop the greedy
policy of one checkpoint can complete 98% of held-out lane changes and the next, 10,000 steps
later, 78% (benchmarks/README.md, "Learning bar"). Keeping the best checkpoint seen is what
practitioners do (Stable-Baselines3's ``EvalCallback``, d3rlpy's evaluators); here the score
comes free from the run itself: the lane changes that ended during the interval before each
checkpoint, driven by the training policy (greedy + the exploration noise of that time), so no
simulation is added and the held-out evaluation seeds stay untouched.

Score = completed / (completed + collided + truncated): what the lateral controller decided.
Aborts are left out — the gap re-check of the longitudinal module calls them, not the
controller. Intervals with fewer than :data:`MIN_LANE_CHANGES` scored lane changes (offline
training has none) score nothing and never become ``best``; ties go to the later checkpoint.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Any

from lcpipe.rl.checkpoint import BEST, META_FILE, resolve_checkpoint, write_pointer

MIN_LANE_CHANGES = 20
SCORED = ("completed", "collided", "truncated")


def best_checkpoint(checkpoints_dir: Path) -> tuple[Path, float] | None:
    """The step folder ``checkpoints/best`` points at and its completed share (None: no best)."""
    pointer = Path(checkpoints_dir) / BEST
    if not pointer.is_file():
        return None
    step_dir = resolve_checkpoint(pointer)
    meta = json.loads((step_dir / META_FILE).read_text())
    return step_dir, float(meta["selection"]["completed_share"])


class BestCheckpoint:
    """Counts outcomes between checkpoints and moves the ``best`` pointer (module docstring)."""

    def __init__(self, checkpoints_dir: Path) -> None:
        self.checkpoints_dir = Path(checkpoints_dir)
        self.outcomes: Counter[str] = Counter()
        best = best_checkpoint(self.checkpoints_dir)  # resuming: the best so far
        self.best_share = -1.0 if best is None else best[1]

    def record(self, outcome: str) -> None:
        """One lane change that ended with ``outcome``."""
        self.outcomes[outcome] += 1

    def interval_score(self) -> dict[str, Any]:
        """The score of the interval so far, for the checkpoint's ``meta.json``."""
        n = sum(self.outcomes[o] for o in SCORED)
        share = self.outcomes["completed"] / n if n >= MIN_LANE_CHANGES else None
        return {"completed_share": share, "lane_changes": n, "outcomes": dict(self.outcomes)}

    def saved(self, step_dir: Path, score: dict[str, Any]) -> None:
        """``step_dir`` was saved with ``score``: move ``best`` there if it is the best so far;
        start the next interval."""
        share = score["completed_share"]
        if share is not None and share >= self.best_share:
            self.best_share = share
            write_pointer(step_dir, BEST)
        self.outcomes.clear()
