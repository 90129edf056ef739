"""Q-learning with the quadratic Q-function: ONE loop for online and offline training.

Read top to bottom (after CleanRL's ``dqn.py``): set-up, then the loop — new data from the source,
a TD update on a replay minibatch, the target-network update, logging and checkpoints.

The TD target (paper §3.3.4; NAF, Gu et al. 2016): since A(s) < 0, max_a Q(s', a) = C(s'), so

    y = r + γ · (1 − terminated) · C_target(s', terminal = terminated)

computed with the *target* network. A truncated transition (time limit, end of a log) is not a
terminal one: it bootstraps. The current state s of a stored transition is never terminal, so
Q(s, a) is evaluated with the terminal flag 0. With ``offline.behaviour_constraint = λ > 0`` the
loss gains ``λ · mean(((B(s) − a_logged) / a_max)²)``, which keeps the greedy action, and so the
value C(s) it defines, near the logged actions (TD3+BC, Fujimoto & Gu 2021) against extrapolation
error (Fujimoto et al. 2019).

Speed: the nets are tiny, so every tensor operation's fixed cost matters. The parameters of the
online and target networks live in one flat buffer each (:mod:`lcpipe.rl.optim`), making the Adam
step, the gradient clip and the target update one operation each, and the loss's gradient is
written out by hand (:mod:`lcpipe.rl.gradients`) instead of recorded by autograd.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from threadpoolctl import threadpool_limits
from torch import Tensor

from lcpipe.config import to_toml
from lcpipe.errors import CheckpointError, ConfigError, TrainingError
from lcpipe.observation import spec_fields
from lcpipe.rl.checkpoint import (
    LAST,
    check_resumable,
    load_checkpoint,
    save_checkpoint,
    train_state_part,
)
from lcpipe.rl.config import TargetConfig, TrainConfig
from lcpipe.rl.gradients import NetArrays, loss_and_grad, td_target
from lcpipe.rl.metrics import METRICS_FILE, MetricsWriter
from lcpipe.rl.optim import FlatAdam, flatten_parameters, learning_rate
from lcpipe.rl.policy import ExplorationPolicy
from lcpipe.rl.qnet import QNetwork
from lcpipe.rl.replay import ReplayBuffer
from lcpipe.rl.selection import BestCheckpoint
from lcpipe.rl.source import TransitionSource

CHECKPOINTS = "checkpoints"
CONFIG_FILE = "config.toml"


@dataclass
class TrainResult:
    """What a training run produced."""

    run_dir: Path
    step: int
    checkpoint: Path
    model: QNetwork
    metrics_path: Path
    updates_per_s: float


def default_run_dir(cfg: TrainConfig, root: Path = Path("runs")) -> Path:
    """``runs/<name>``."""
    return root / cfg.name


def update_target(target_flat: Tensor, flat: Tensor, cfg: TargetConfig, step: int) -> None:
    """Soft (Polyak, every update) or periodic (hard copy every ``interval``) target update."""
    with torch.no_grad():
        if cfg.kind == "soft":
            target_flat.lerp_(flat, cfg.tau)
        elif step % cfg.interval == 0:
            target_flat.copy_(flat)


def train(
    cfg: TrainConfig,
    source: TransitionSource,
    run_dir: Path,
    *,
    resume: bool = False,
    on_log: Callable[[dict[str, Any]], None] | None = None,
) -> TrainResult:
    """Train (or, with ``resume``, continue) a quadratic-Q agent on ``source`` in ``run_dir``.

    Writes ``run_dir/config.toml``, ``run_dir/metrics.jsonl`` and checkpoints under
    ``run_dir/checkpoints/`` (with the ``last`` pointer, and online the ``best`` one of
    :mod:`lcpipe.rl.selection`). Raises :class:`TrainingError` on a non-finite loss (the last good
    checkpoint stays in place), :class:`CheckpointError` when resuming with a changed config or
    starting over a run that already has checkpoints.

    ``cfg.threads`` bounds torch's threads and numpy's BLAS pool alike: on a 2-core machine an
    unbounded OpenBLAS pool made a batch-256 matrix product 1.5x slower on a quiet machine and
    3.5x slower with the other core busy (``benchmarks/bench_ops.py``).
    """
    torch.set_num_threads(cfg.threads)
    with threadpool_limits(limits=cfg.threads, user_api="blas"):
        return _train(cfg, source, run_dir, resume=resume, on_log=on_log)


def _train(
    cfg: TrainConfig,
    source: TransitionSource,
    run_dir: Path,
    *,
    resume: bool,
    on_log: Callable[[dict[str, Any]], None] | None,
) -> TrainResult:
    """:func:`train`, within its thread limits."""
    # --- set-up -------------------------------------------------------------------------------
    torch.manual_seed(cfg.seed)
    run_dir = Path(run_dir)
    ckpt_dir = run_dir / CHECKPOINTS
    obs_dim = len(spec_fields(cfg.observation))
    if source.obs_dim != obs_dim:
        raise ConfigError(
            f"observation = {cfg.observation!r}: the spec has {obs_dim} dims, "
            f"the transition source gives {source.obs_dim}"
        )
    ckpt = None
    if resume:
        ckpt = load_checkpoint(ckpt_dir, train_state=True)
        check_resumable(ckpt, cfg)
    elif (ckpt_dir / LAST).exists():
        raise CheckpointError(
            f"{ckpt_dir}: this run already has checkpoints; resume it or choose another name"
        )

    buffer = ReplayBuffer(cfg.replay_capacity, obs_dim, seed=cfg.seed)
    source.fill(buffer, cfg.learning_starts)
    if len(buffer) == 0:
        raise TrainingError("the transition source gave no transitions to learn from")

    model = QNetwork(obs_dim, cfg.network)
    model.set_normalization(*buffer.obs_stats())
    target = QNetwork(obs_dim, cfg.network)
    target.requires_grad_(False)
    start, last_ckpt = 0, None
    if ckpt is not None:
        model.load_state_dict(ckpt.model.state_dict())
        target.load_state_dict(train_state_part(ckpt, "target"))
        start, last_ckpt = ckpt.step, ckpt.path
    else:
        target.load_state_dict(model.state_dict())
    flat, grad = flatten_parameters(model)
    target_flat, _ = flatten_parameters(target)
    net, target_net = NetArrays(model), NetArrays(target)
    optimizer = FlatAdam(flat, grad, lr=cfg.optim.lr, eps=cfg.optim.adam_eps)
    policy = ExplorationPolicy(net, cfg.exploration, seed=cfg.seed + 1)
    if ckpt is not None:
        try:
            optimizer.load_state_dict(train_state_part(ckpt, "optim"))
            buffer.rng.bit_generator.state = ckpt.meta["rng"]["replay"]
            policy.rng.bit_generator.state = ckpt.meta["rng"]["exploration"]
        except (KeyError, ValueError, TypeError) as exc:
            raise CheckpointError(f"{ckpt.path}: corrupt training state ({exc})") from None
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / CONFIG_FILE).write_text(to_toml(cfg))

    best = BestCheckpoint(ckpt_dir)

    def checkpoint(step: int) -> Path:
        if not torch.isfinite(flat).all():
            raise TrainingError(
                f"step {step}: non-finite weights; not checkpointed (last good: {last_ckpt})"
            )
        state = {f"target.{k}": v for k, v in target.state_dict().items()}
        state.update({f"optim.{k}": v for k, v in optimizer.state_dict().items()})
        rng = {
            "replay": buffer.rng.bit_generator.state,
            "exploration": policy.rng.bit_generator.state,
        }
        score = best.interval_score()
        step_dir = save_checkpoint(
            ckpt_dir,
            step,
            cfg,
            model,
            train_state=state,
            dataset_ids=source.dataset_ids,
            extra_meta={
                "rng": rng,
                "buffer_size": len(buffer),
                "buffer_added": buffer.added,
                "selection": score,
            },
        )
        best.saved(step_dir, score)
        return step_dir

    # --- the loop -----------------------------------------------------------------------------
    sums = {"td_loss": 0.0, "bc_loss": 0.0, "grad_norm": 0.0}
    n_sum, t_log, rate = 0, time.perf_counter(), 0.0
    t_start, step = time.perf_counter(), start
    with MetricsWriter(run_dir / METRICS_FILE, truncate_after=start) as log:
        for step in range(start + 1, cfg.steps + 1):
            # 1. new data: an online source takes one simulator step with the exploration policy
            policy.step = step
            for episode in source.step(buffer, policy):
                log.episode(step, episode)
                best.record(episode.outcome)

            # 2. TD update on a uniform replay minibatch
            optimizer.lr = learning_rate(cfg.optim, step, cfg.steps)
            batch = buffer.sample(cfg.batch_size)
            info = loss_and_grad(net, batch, td_target(target_net, batch, cfg.gamma), cfg)
            loss_value = info.loss
            if not math.isfinite(loss_value):
                raise TrainingError(
                    f"step {step}: the loss is {loss_value} (non-finite); training stopped, last "
                    f"good checkpoint: {last_ckpt or 'none yet'}; try a lower optim.lr or "
                    "optim.grad_clip_norm, or check the rewards and observations of the data"
                )
            grad_norm = optimizer.clip_grad_norm(cfg.optim.grad_clip_norm)
            if not math.isfinite(grad_norm):
                raise TrainingError(
                    f"step {step}: the gradient norm is {grad_norm}; training stopped, last good "
                    f"checkpoint: {last_ckpt or 'none yet'}; try a lower optim.lr"
                )
            optimizer.step()

            # 3. target network
            update_target(target_flat, flat, cfg.target, step)
            source.on_update(step)

            # 4. log and checkpoint
            sums["td_loss"] += info.td_loss
            sums["bc_loss"] += info.bc_loss or 0.0
            sums["grad_norm"] += grad_norm
            n_sum += 1
            if step % cfg.log_interval == 0 or step == cfg.steps:
                now = time.perf_counter()
                rate = n_sum / max(now - t_log, 1e-9)
                record = {k: v / n_sum for k, v in sums.items()}
                record.update(
                    mean_q=info.mean_q,
                    noise_std=policy.std,
                    lr=optimizer.lr,
                    updates_per_s=rate,
                    buffer_size=len(buffer),
                )
                log.update(step, **record)
                if on_log is not None:
                    on_log({"step": step, **record})
                sums = dict.fromkeys(sums, 0.0)
                n_sum, t_log = 0, now
            if step % cfg.checkpoint_interval == 0:
                last_ckpt = checkpoint(step)

        if last_ckpt is None or not last_ckpt.name.endswith(f"{step:010d}"):
            last_ckpt = checkpoint(step)
    elapsed = time.perf_counter() - t_start
    return TrainResult(
        run_dir=run_dir,
        step=step,
        checkpoint=last_ckpt,
        model=model,
        metrics_path=run_dir / METRICS_FILE,
        updates_per_s=(step - start) / elapsed if elapsed > 0 else rate,
    )


def resume_training(
    cfg: TrainConfig,
    source: TransitionSource,
    run_dir: Path,
    *,
    on_log: Callable[[dict[str, Any]], None] | None = None,
) -> TrainResult:
    """``--resume``: continue the run in ``run_dir`` from its ``last`` checkpoint up to
    ``cfg.steps``; refuses (CheckpointError naming the keys) a config that changed other than
    ``steps``/``threads``."""
    return train(cfg, source, run_dir, resume=True, on_log=on_log)
