"""The training loop: TD target, termination vs truncation, learning, NaN handling, resume."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest
import torch

from lcpipe.errors import CheckpointError, ConfigError, TrainingError
from lcpipe.rl import ArraySource, EpisodeRecord, ReplayBuffer, load_checkpoint, train
from lcpipe.rl.gradients import NetArrays, loss_and_grad, td_target
from lcpipe.rl.metrics import read_metrics
from lcpipe.rl.optim import FlatAdam, flatten_parameters
from lcpipe.rl.qnet import QNetwork
from lcpipe.rl.replay import Batch
from lcpipe.rl.source import Policy, TransitionSource
from lcpipe.rl.trainer import update_target

from .algo_harness import fit_predict_save_load
from .conftest import make_config, synthetic_arrays, toy_arrays, toy_target


def _batch(n: int = 6, dim: int = 8, **flags: list[float]) -> Batch:
    rng = np.random.default_rng(0)
    f32 = np.float32
    return Batch(
        obs=rng.normal(size=(n, dim)).astype(f32),
        action=(rng.random(n) - 0.5).astype(f32),
        reward=(rng.random(n) - 1.0).astype(f32),
        next_obs=rng.normal(size=(n, dim)).astype(f32),
        terminated=np.array(flags.get("terminated", [0.0] * n), f32),
        truncated=np.array(flags.get("truncated", [0.0] * n), f32),
    )


def _pair(cfg) -> tuple[QNetwork, QNetwork]:
    torch.manual_seed(0)
    model, target = QNetwork(8, cfg.network), QNetwork(8, cfg.network)
    target.load_state_dict(model.state_dict())
    return model, target


def _q(model: QNetwork, batch: Batch) -> np.ndarray:
    return model.q(torch.from_numpy(batch.obs), torch.from_numpy(batch.action)).detach().numpy()


def test_td_target_uses_the_target_networks_value() -> None:
    cfg = make_config(gamma=0.9)
    model, target = _pair(cfg)
    target_net = NetArrays(target)
    batch = _batch()
    y0 = td_target(target_net, batch, cfg.gamma)
    q0 = _q(model, batch)
    with torch.no_grad():
        target.b2[1] += 1.0  # C_target(s') rises by exactly 1
    y1 = td_target(target_net, batch, cfg.gamma)
    np.testing.assert_allclose(y1 - y0, np.full_like(y0, 0.9), rtol=1e-5)
    np.testing.assert_array_equal(_q(model, batch), q0)
    with torch.no_grad():
        model.b2[1] += 5.0  # changing the online net leaves the target alone
    np.testing.assert_array_equal(td_target(target_net, batch, cfg.gamma), y1)


def test_truncated_transitions_bootstrap_terminated_do_not() -> None:
    cfg = make_config(gamma=0.9)
    _, target = _pair(cfg)
    batch = _batch(n=4, terminated=[1.0, 0.0, 0.0, 1.0], truncated=[0.0, 1.0, 0.0, 1.0])
    y = td_target(NetArrays(target), batch, cfg.gamma)
    c_next = target.value(torch.from_numpy(batch.next_obs), torch.from_numpy(batch.terminated))
    expected = batch.reward + 0.9 * np.array([0.0, 1.0, 1.0, 0.0]) * c_next.detach().numpy()
    np.testing.assert_allclose(y, expected, rtol=1e-5, atol=1e-6)
    assert np.all(c_next.detach().numpy()[1:3] != 0)


def test_target_network_updates() -> None:
    flat, target = torch.ones(5), torch.zeros(5)
    soft = make_config(target__kind="soft", target__tau=0.25).target
    update_target(target, flat, soft, step=1)
    torch.testing.assert_close(target, torch.full((5,), 0.25))
    periodic = make_config(target__kind="periodic", target__interval=3).target
    target.zero_()
    update_target(target, flat, periodic, step=2)
    assert torch.all(target == 0)
    update_target(target, flat, periodic, step=3)
    assert torch.all(target == 1)


@pytest.mark.parametrize("loss", ["huber", "mse"])
def test_loss_falls_on_a_fixed_batch(loss: str) -> None:
    cfg = make_config(loss=loss, optim__lr=0.003, network__hidden_ac=100, network__hidden_b=150)
    model, target = _pair(cfg)
    flat, grad = flatten_parameters(model)
    net = NetArrays(model)
    opt = FlatAdam(flat, grad, lr=cfg.optim.lr)
    batch = _batch(n=64)
    y = td_target(NetArrays(target), batch, cfg.gamma)  # target fixed: a regression problem
    losses = []
    for _ in range(200):
        losses.append(loss_and_grad(net, batch, y, cfg).loss)
        opt.clip_grad_norm(cfg.optim.grad_clip_norm)
        opt.step()
    assert losses[-1] < 0.05 * losses[0]


def test_behaviour_constraint_pulls_greedy_towards_logged_actions(tmp_path: Path) -> None:
    arrays = synthetic_arrays(2_000)
    arrays["action"] = np.full_like(arrays["action"], 0.3)
    arrays["reward"] = np.zeros_like(arrays["reward"])  # TD alone says nothing about B
    gap = {}
    for lam in (0.0, 10.0):
        cfg = make_config(steps=300, offline__behaviour_constraint=lam, optim__lr=0.003)
        res = train(cfg, ArraySource(arrays), tmp_path / f"lam{lam}")
        with torch.no_grad():
            b = res.model.greedy(torch.from_numpy(arrays["obs"][:500]))
        gap[lam] = float((b - 0.3).abs().mean())
        bc = [m["bc_loss"] for m in read_metrics(res.metrics_path, kind="update")]
        assert (lam == 0.0) == all(x == 0.0 for x in bc)
    assert gap[10.0] < 0.03 < gap[0.0]


def test_learns_the_optimal_action_of_a_one_step_problem(tmp_path: Path) -> None:
    arrays = toy_arrays()
    cfg = make_config(
        steps=1500,
        batch_size=128,
        gamma=0.0,
        optim__lr=0.003,
        network__hidden_ac=64,
        network__hidden_b=64,
        target__kind="periodic",
        checkpoint_interval=10_000,
        log_interval=100,
    )
    actions, _ = fit_predict_save_load(cfg, arrays, tmp_path / "toy", n_predict=500)
    err = np.abs(actions - toy_target(arrays["obs"][:500]))
    assert err.mean() < 0.03 and np.quantile(err, 0.9) < 0.06, (err.mean(), err.max())
    metrics = read_metrics(tmp_path / "toy" / "metrics.jsonl", kind="update")
    assert [m["step"] for m in metrics][:3] == [100, 200, 300]
    assert metrics[-1]["td_loss"] < 0.1 * metrics[0]["td_loss"]
    assert {"td_loss", "mean_q", "grad_norm", "updates_per_s"} <= metrics[-1].keys()


def test_checkpoint_layout_and_meta(tmp_path: Path) -> None:
    cfg = make_config(steps=30, checkpoint_interval=10)
    res = train(cfg, ArraySource(synthetic_arrays(), dataset_ids=("ds@1",)), tmp_path / "run")
    ckpts = tmp_path / "run" / "checkpoints"
    names = sorted(p.name for p in ckpts.iterdir())
    assert names == ["last", "step_0000000010", "step_0000000020", "step_0000000030"]
    assert (ckpts / "last").read_text().strip() == "step_0000000030"
    assert res.checkpoint == ckpts / "step_0000000030"
    meta = json.loads((res.checkpoint / "meta.json").read_text())
    assert meta["step"] == 30 and meta["dataset_ids"] == ["ds@1"]
    assert meta["observation_spec"] == "paper" and meta["config"]["optim"]["lr"] == 0.01
    assert {"lcpipe", "torch", "numpy", "safetensors"} <= meta["versions"].keys()
    from safetensors.torch import load_file

    tensors = load_file(str(res.checkpoint / "model.safetensors"))
    assert {"obs_mean", "obs_std", "w1", "b2"} <= tensors.keys()
    assert (tmp_path / "run" / "config.toml").is_file()


def test_nan_loss_raises_and_keeps_the_last_good_checkpoint(tmp_path: Path) -> None:
    class Poisoned(ArraySource):
        def fill(self, buffer: ReplayBuffer, n_steps: int) -> None:
            super().fill(buffer, n_steps)
            self.buffer = buffer

        def on_update(self, step: int) -> None:
            if step == 12:
                self.buffer.arrays()["reward"][:] = np.nan

    cfg = make_config(steps=40, checkpoint_interval=10)
    with pytest.raises(TrainingError, match=r"step 13: the loss is nan .*step_0000000010"):
        train(cfg, Poisoned(synthetic_arrays()), tmp_path / "run")
    ckpt = load_checkpoint(tmp_path / "run")
    assert ckpt.step == 10
    assert all(torch.isfinite(p).all() for p in ckpt.model.parameters())


def test_resume_continues_exactly_and_refuses_a_changed_config(tmp_path: Path) -> None:
    arrays = synthetic_arrays()
    full = train(make_config(steps=40, checkpoint_interval=20), ArraySource(arrays), tmp_path / "a")
    train(make_config(steps=20, checkpoint_interval=20), ArraySource(arrays), tmp_path / "b")
    with pytest.raises(CheckpointError, match="already has checkpoints"):
        train(make_config(steps=40), ArraySource(arrays), tmp_path / "b")
    changed = r"gamma \(0\.9 -> 0\.5\), optim\.lr \(0\.01 -> 0\.001\)"
    with pytest.raises(CheckpointError, match=changed):
        train(
            make_config(steps=40, checkpoint_interval=20, optim__lr=0.001, gamma=0.5),
            ArraySource(arrays),
            tmp_path / "b",
            resume=True,
        )
    resumed = train(
        make_config(steps=40, checkpoint_interval=20),
        ArraySource(arrays),
        tmp_path / "b",
        resume=True,
    )
    assert resumed.step == 40
    for (name, a), b in zip(
        full.model.state_dict().items(), resumed.model.state_dict().values(), strict=True
    ):
        assert torch.equal(a, b), name
    steps = [m["step"] for m in read_metrics(tmp_path / "b" / "metrics.jsonl", kind="update")]
    assert steps == sorted(set(steps)) and steps[-1] == 40


def test_observation_spec_must_match_the_source(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="10 dims"):
        train(make_config(observation="extended"), ArraySource(synthetic_arrays()), tmp_path)


def test_offline_dataset_must_fit_the_buffer(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="replay_capacity"):
        train(make_config(replay_capacity=100), ArraySource(synthetic_arrays()), tmp_path)


class LineWorld:
    """A toy online source: n agents drive a 1-D offset d to 0 with 'yaw acceleration' a.

    d' = d + dt·v, v' = v + dt·a; reward = −|a| − |v| − 0.05|d| (the paper's three terms);
    an episode ends at |d| < 0.05 and |v| < 0.05 (terminated) or after 60 steps (truncated).
    """

    obs_dim = 8
    dataset_ids: tuple[str, ...] = ()

    def __init__(self, n: int = 8, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)
        self.n = n
        self.state = np.zeros((n, 3))  # d, v, t
        self.returns = np.zeros((n, 3))
        for i in range(n):
            self._reset(i)
        self.updates: list[int] = []
        self.episodes = 0

    def _reset(self, i: int) -> None:
        self.state[i] = (self.rng.uniform(-3.75, 3.75), 0.0, 0.0)
        self.returns[i] = 0.0

    def _obs(self) -> np.ndarray:
        obs = np.zeros((self.n, 8), np.float32)
        obs[:, 0], obs[:, 1] = self.state[:, 0], self.state[:, 1]
        return obs

    def _advance(self, actions: np.ndarray, buffer: ReplayBuffer) -> list[EpisodeRecord]:
        obs = self._obs()
        d, v, t = self.state.T.copy()
        a = np.clip(actions, -0.5, 0.5)
        v2, d2 = v + 0.1 * a, d + 0.1 * v
        parts = np.stack([-np.abs(a), -np.abs(v2), -0.05 * np.abs(d2)], 1)
        self.state[:] = np.stack([d2, v2, t + 1], 1)
        self.returns += parts
        term = (np.abs(d2) < 0.05) & (np.abs(v2) < 0.05)
        trunc = ~term & (t + 1 >= 60)
        buffer.add(obs, a, parts.sum(1), self._obs(), term, trunc)
        done = []
        for i in np.flatnonzero(term | trunc):
            r = self.returns[i]
            done.append(
                EpisodeRecord(
                    float(r.sum()),
                    *map(float, r),
                    outcome="completed" if term[i] else "truncated",
                    length_steps=int(t[i] + 1),
                )
            )
            self._reset(i)
        self.episodes += len(done)
        return done

    def fill(self, buffer: ReplayBuffer, n_steps: int) -> None:
        while len(buffer) < n_steps:
            self._advance(self.rng.uniform(-0.5, 0.5, self.n), buffer)

    def step(self, buffer: ReplayBuffer, policy: Policy) -> Sequence[EpisodeRecord]:
        actions = policy.act(self._obs())
        assert actions.shape == (self.n,) and actions.dtype == np.float64
        assert np.all(np.abs(actions) <= 0.5)
        return self._advance(actions, buffer)

    def on_update(self, step: int) -> None:
        self.updates.append(step)


def test_online_source_plugs_in(tmp_path: Path) -> None:
    source = LineWorld()
    assert isinstance(source, TransitionSource)
    cfg = make_config(steps=120, learning_starts=200, exploration__decay_steps=100)
    res = train(cfg, source, tmp_path / "online")
    assert source.updates == list(range(1, 121))
    episodes = read_metrics(res.metrics_path, kind="episode")
    assert len(episodes) == source.episodes > 0
    e = episodes[0]
    assert e["total_reward"] == pytest.approx(
        e["reward_acce"] + e["reward_rate"] + e["reward_time"]
    )
    assert e["outcome"] in {"completed", "truncated"}
    updates = read_metrics(res.metrics_path, kind="update")
    assert updates[-1]["noise_std"] == pytest.approx(cfg.exploration.std_end_radps2)
    assert updates[-1]["buffer_size"] == 200 + 120 * 8
