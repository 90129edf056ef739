"""Training config: the learner's hyperparameters as frozen dataclasses (see :mod:`lcpipe.config`).

The defaults are the paper's where the paper states them (Wang, Chan, de La Fortelle 2018, §3.3
and §IV: 40,000 training steps, learning rate 0.01, discount 0.9, A and C nets with 100 hidden
units, three B nets with 150) and our choices, named as such, where it does not (batch size,
replay capacity, target-network update, loss, exploration schedule, gradient clipping).

Load one with ``lcpipe.config.load(TrainConfig, Path("configs/train/paper.toml"), overrides)``.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

from lcpipe.config import RewardConfig, param


@dataclasses.dataclass(frozen=True)
class NetworkConfig:
    """The quadratic Q-function approximator, paper eq. (7) and Figs. 1-2."""

    hidden_ac: int = param(100, "hidden units of the A and C nets (paper: 100)", lo=1, hi=4096)
    hidden_b: int = param(
        150, "hidden units of each of the three B nets: a_pre, beta_sen, a_max (paper: 150)", lo=1
    )
    activation: Literal["relu", "tanh", "elu", "silu"] = param(
        "relu", "hidden-layer activation (not stated in the paper; our choice)"
    )
    a_max_radps2: float = param(
        0.5,
        "action bound: the state-dependent bound a_max(s) lies in (0, this] [rad/s^2]; "
        "match the scenario's lane_change.yaw_accel_max_radps2",
        lo=1e-3,
        hi=100.0,
    )
    a_epsilon: float = param(
        1e-4,
        "A(s) = -(softplus(net_A(s)) + this), so Q is strictly concave in a [reward/(rad/s^2)^2]",
        lo=1e-8,
        hi=1.0,
    )


@dataclasses.dataclass(frozen=True)
class OptimConfig:
    """Adam on the TD loss."""

    lr: float = param(0.01, "Adam learning rate alpha (paper: 0.01)", lo=0.0, hi=10.0)
    adam_eps: float = param(1e-8, "Adam epsilon", lo=0.0, hi=1.0)
    lr_decay: Literal["none", "linear", "cosine"] = param(
        "none",
        "learning-rate schedule over the run's steps: constant (paper), or falling linearly or "
        "along a half cosine (Loshchilov & Hutter 2017, no restarts) to lr * lr_end_fraction",
    )
    lr_end_fraction: float = param(
        0.1, "with lr_decay: the learning rate at the last step as a fraction of lr", lo=0.0, hi=1.0
    )
    grad_clip_norm: float = param(
        10.0, "clip the global gradient L2 norm to this; 0 disables (our choice)", lo=0.0
    )


@dataclasses.dataclass(frozen=True)
class TargetConfig:
    """How the target network follows the online one."""

    kind: Literal["soft", "periodic"] = param(
        "soft", "'soft': Polyak averaging every update; 'periodic': hard copy every interval"
    )
    tau: float = param(0.005, "'soft': target <- (1 - tau) target + tau online [-]", lo=0.0, hi=1.0)
    interval: int = param(1000, "'periodic': updates between hard copies", lo=1)


@dataclasses.dataclass(frozen=True)
class ExplorationConfig:
    """Gaussian noise added to the greedy action B(s) by the online source's policy."""

    kind: Literal["none", "gaussian"] = param("gaussian", "exploration noise kind")
    std_start_radps2: float = param(0.2, "noise std at update 0 [rad/s^2]", lo=0.0)
    std_end_radps2: float = param(0.02, "noise std after decay_steps [rad/s^2]", lo=0.0)
    decay_steps: int = param(
        20_000, "updates over which the std falls linearly from start to end", lo=1
    )


@dataclasses.dataclass(frozen=True)
class OfflineConfig:
    """Counter-measures for learning from fixed logs (extrapolation error, Fujimoto et al. 2019)."""

    behaviour_constraint: float = param(
        0.0,
        "weight lambda of the behaviour-cloning term lambda * mean(((B(s) - a_logged) / a_max)^2) "
        "added to the TD loss (TD3+BC style, Fujimoto & Gu 2021); applied to every batch, so "
        "meant for offline training (online it would pull B toward the agent's own noisy "
        "actions); 0 disables (paper) [-]",
        lo=0.0,
    )


@dataclasses.dataclass(frozen=True)
class OnlineConfig:
    """The simulator in the loop (``lcpipe train`` without ``--from-logs``): the scenario file
    given with ``--scenario`` (default ``configs/paper.toml``) with these values on top."""

    worlds: int = param(
        8, "worlds side by side; each step adds every lane-changing agent's transition", lo=1
    )
    command_rate_per_s: float = param(
        0.05, "lane-change commands per eligible vehicle per second in the loop [1/s]", lo=0.0
    )
    warmup_s: float = param(40.0, "simulated time before the first step, road filling [s]", lo=0)
    actor_process: bool = param(
        True,
        "run the simulator, its MCAP log and the transition pairing in a second process, in "
        "lockstep with the trainer, so they overlap the gradient update (lcpipe.rl.actor); "
        "false: everything in one process, in turn",
    )

    def scenario_overrides(self) -> list[str]:
        """These values as dotted overrides of the scenario config."""
        return [
            f"run.worlds={self.worlds}",
            f"lane_change.command_rate_per_s={self.command_rate_per_s}",
            f"run.warmup_s={self.warmup_s}",
        ]


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything that defines a training run; the resolved form is stored with every checkpoint."""

    name: str = param("paper", "run name; the run folder is runs/<name>")
    observation: Literal["paper", "extended"] = param(
        "paper", "observation spec (lcpipe.observation): 'paper' (8 dims) or 'extended' (10 dims)"
    )
    seed: int = param(0, "seed of network init, replay sampling and exploration noise", lo=0)
    threads: int = param(
        1,
        "torch intra-op threads; 1 is fastest for these small nets (more threads oversubscribe)",
        lo=1,
        hi=256,
    )
    steps: int = param(
        40_000,
        "training steps, one gradient update each (online: one simulator step of dt each, after "
        "the warm-up) (paper: 40,000)",
        lo=0,
    )
    batch_size: int = param(64, "transitions per gradient update (our choice)", lo=1)
    replay_capacity: int = param(
        200_000, "replay buffer capacity [transitions]; offline: must hold the whole dataset", lo=1
    )
    learning_starts: int = param(
        1_000,
        "online: transitions collected before the first update (warm-up); also the data the "
        "observation normalization is computed from [transitions]",
        lo=0,
    )
    gamma: float = param(0.9, "discount factor (paper: 0.9) [-]", lo=0.0, hi=1.0)
    loss: Literal["huber", "mse"] = param("huber", "TD loss on Q(s,a) - target")
    huber_delta: float = param(1.0, "'huber': quadratic within this TD error [reward]", lo=1e-6)
    log_interval: int = param(100, "updates between training-metric records", lo=1)
    checkpoint_interval: int = param(
        10_000, "updates between checkpoints (and one at the end)", lo=1
    )
    network: NetworkConfig = NetworkConfig()
    optim: OptimConfig = OptimConfig()
    target: TargetConfig = TargetConfig()
    exploration: ExplorationConfig = ExplorationConfig()
    offline: OfflineConfig = OfflineConfig()
    online: OnlineConfig = OnlineConfig()
    #: per-step reward weights, paper eqs. (3)-(5), handed to the transition source (the online
    #: source computes rewards with them)
    reward: RewardConfig = RewardConfig()  # noqa: RUF009 (frozen, immutable)


#: Keys that may change when a run is resumed (extend training, run on another machine).
RESUMABLE_KEYS: frozenset[str] = frozenset({"steps", "threads"})
