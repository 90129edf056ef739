"""The simulator in a second process, overlapping the gradient update (``online.actor_process``).

One online training step is a simulator step, its MCAP write, the transition pairing (together
~2 ms at 8 worlds on the development machine) and a gradient update (~1.2 ms at batch 256), all
on one core when run in turn. :class:`ActorProcessSource` runs the :class:`OnlineSource` in a
spawned worker process (the *actor*) and keeps the policy and the learner in the trainer's
process, so on two cores a step costs about the larger of the two instead of their sum.

The two processes run in lockstep, one exchange per simulator step:

1. the actor's simulator reaches the lateral action of step t and sends the agents' observations,
   together with the transitions and finished lane changes of step t − 1;
2. the trainer adds those transitions to the replay buffer, acts with its exploration policy
   (the weights after update t − 1, as in the single-process loop) and replies with the actions;
3. the actor finishes step t (integration, MCAP write, pairing) and runs step t + 1 up to its
   action, while the trainer does update t.

So the policy and its noise stream are exactly those of the single-process loop; what differs is
that update t samples a buffer without step t's ~20 transitions (they arrive for update t + 1),
and the lane changes that ended in step t are logged at training step t + 1. A step in which no
vehicle is changing lanes still makes one exchange (with no observations), so trainer step t
stays simulator step t. At the end the trainer answers the actor's last request (step T + 1) and
the actor then logs the closing step, which truncates every running manoeuvre, as the
single-process source does: the log has that one step more.

An exception in the actor (a full disk, a bug) ends the exchange with the actor's one-line error
raised in the trainer; an exception in the trainer stops the actor, whose shard writer then
leaves the usual valid ``*.incomplete.mcap`` file.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing as mp
import traceback
from collections.abc import Mapping, Sequence
from multiprocessing.connection import Connection
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from lcpipe.config import ScenarioConfig
from lcpipe.errors import LcpipeError
from lcpipe.observation import spec_fields
from lcpipe.rl.config import TrainConfig
from lcpipe.rl.online import DATASET_DIR, OnlineSource
from lcpipe.rl.replay import ReplayBuffer
from lcpipe.rl.source import EpisodeRecord, Policy
from lcpipe.sim.runner import ShardCounts

log = logging.getLogger(__name__)

_JOIN_TIMEOUT_S = 30.0


class ActorError(LcpipeError):
    """The actor process failed; the message is its error."""


# -- the actor process ---------------------------------------------------------------------------


class _Collector:
    """Stands in for the replay buffer in the actor: keeps the transitions to send."""

    def __init__(self) -> None:
        self.parts: list[dict[str, np.ndarray]] = []
        self.count = 0

    def __len__(self) -> int:
        return self.count

    def extend(self, transitions: Mapping[str, np.ndarray]) -> None:
        self.parts.append(dict(transitions))
        self.count += len(transitions["action"])

    def take(self) -> dict[str, np.ndarray] | None:
        """All transitions kept since the last take, concatenated (None if there are none)."""
        parts, self.parts = self.parts, []
        if not parts:
            return None
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


class _StopRequestedError(Exception):
    """The trainer stopped the actor (an error on the trainer's side)."""


class _RemotePolicy:
    """The actor's policy: sends the observations, with the results finished since the last
    exchange, to the trainer and returns its actions."""

    def __init__(self, conn: Connection, collector: _Collector) -> None:
        self.conn = conn
        self.collector = collector
        self.episodes: list[EpisodeRecord] = []
        self.asked = False  # did the current step exchange yet?
        self.last = False  # the trainer's reply said: this is the last step

    def act(self, obs: np.ndarray) -> np.ndarray:
        self.conn.send(("act", obs, self.collector.take(), self.episodes))
        self.episodes, self.asked = [], True
        reply, actions = self.conn.recv()
        if reply == "stop":
            raise _StopRequestedError
        self.last = reply == "last"
        return actions


def _actor_main(
    conn: Connection, scenario: ScenarioConfig, cfg: TrainConfig, run_dir: Path
) -> None:
    """The actor process: the online source driven over ``conn`` (see the module docstring)."""
    try:
        collector = _Collector()
        remote = _RemotePolicy(conn, collector)
        with OnlineSource(scenario, cfg, run_dir) as source:
            conn.send(("ready",))
            command, n_steps = conn.recv()
            if command == "stop":  # the trainer failed before its warm-up (e.g. resume refused)
                raise _StopRequestedError
            source.fill(collector, n_steps)
            conn.send(("filled", collector.take()))
            while not remote.last:
                remote.asked = False
                ended = source.step(collector, remote)  # (exchanges, resetting remote.episodes)
                remote.episodes += ended
                if not remote.asked:  # nobody changed lanes: still one exchange this step
                    remote.act(np.zeros((0, source.obs_dim), np.float32))
        conn.send(("closed", source.counts))
    except _StopRequestedError:
        pass
    except BaseException as exc:  # reported to the trainer, which raises it
        line = str(exc) if isinstance(exc, LcpipeError) else f"{type(exc).__name__}: {exc}"
        with contextlib.suppress(OSError):
            conn.send(("error", line, traceback.format_exc()))
    finally:
        conn.close()


# -- the trainer's side --------------------------------------------------------------------------


class ActorProcessSource:
    """The online :class:`~lcpipe.rl.source.TransitionSource` with the simulator in a second
    process; a context manager, like :class:`OnlineSource`, that starts and finishes it."""

    def __init__(self, scenario: ScenarioConfig, cfg: TrainConfig, run_dir: Path) -> None:
        self.obs_dim = len(spec_fields(cfg.observation))
        self.dataset = Path(run_dir) / DATASET_DIR
        self.dataset_ids: tuple[str, ...] = ()
        self.counts = ShardCounts()
        self._policy: Policy | None = None
        ctx = mp.get_context("spawn")
        self._conn, self._child_conn = ctx.Pipe()
        self._process = ctx.Process(
            target=_actor_main,
            args=(self._child_conn, scenario, cfg, Path(run_dir)),
            name="lcpipe-actor",
            daemon=True,
        )

    def __enter__(self) -> ActorProcessSource:
        self._process.start()
        self._child_conn.close()
        self._expect("ready")
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            (obs, _, _) = self._expect("act")  # the actor's request for step T + 1
            self._conn.send(("last", self._act(obs)))
            (self.counts,) = self._expect("closed")
            self._process.join()
            return
        with contextlib.suppress(OSError):
            self._conn.send(("stop", None))
        self._process.join(_JOIN_TIMEOUT_S)
        if self._process.is_alive():
            self._process.terminate()

    # -- TransitionSource ------------------------------------------------------------------------

    def fill(self, buffer: ReplayBuffer, n_steps: int) -> None:
        """Warm-up in the actor (uniform random yaw accelerations) until ``n_steps`` transitions."""
        self._conn.send(("fill", n_steps))
        (transitions,) = self._expect("filled")
        if transitions is not None:
            buffer.extend(transitions)

    def step(self, buffer: ReplayBuffer, policy: Policy) -> Sequence[EpisodeRecord]:
        """Step t − 1's transitions into ``buffer``; step t's actions to the actor."""
        obs, transitions, episodes = self._expect("act")
        if transitions is not None:
            buffer.extend(transitions)
        self._policy = policy
        self._conn.send(("actions", self._act(obs)))
        return episodes

    def on_update(self, step: int) -> None:
        """Nothing scheduled per update."""

    # -- internals -------------------------------------------------------------------------------

    def _act(self, obs: np.ndarray) -> np.ndarray:
        if len(obs) == 0 or self._policy is None:  # (no step yet: a run of 0 steps) hold still
            return np.zeros(len(obs))
        return np.asarray(self._policy.act(obs), dtype=np.float64)

    def _expect(self, kind: str) -> tuple[Any, ...]:
        """The actor's next message, which must be ``kind``; its error is raised here."""
        try:
            message = self._conn.recv()
        except EOFError:
            self._process.join(_JOIN_TIMEOUT_S)
            raise ActorError(
                f"the simulator process stopped unexpectedly (exit code {self._process.exitcode})"
            ) from None
        if message[0] == "error":
            log.debug("actor process traceback:\n%s", message[2])
            raise ActorError(f"simulator process: {message[1]}")
        if message[0] != kind:
            raise ActorError(f"simulator process: expected {kind!r}, got {message[0]!r}")
        return message[1:]
