"""The offline loader rebuilds exactly the transitions the simulator produced."""

import numpy as np
import pytest

from lcpipe.config import RewardConfig
from lcpipe.data.transitions import load_transitions, pair_transitions
from lcpipe.observation import build_observation
from lcpipe.sim.runner import baseline_policy, shard_generators
from lcpipe.sim.world import Simulator
from tests.conftest import TINY, make_scenario


def in_memory_rows(seed: int, shard_index: int) -> list[dict]:
    """The agent rows of one shard, straight from the simulator (same as run_shard)."""
    cfg = make_scenario(*TINY)
    sim_seed, policy_rng = shard_generators(seed, shard_index)
    sim = Simulator(cfg, sim_seed, baseline_policy(cfg, policy_rng))
    for _ in range(round(cfg.run.warmup_s / cfg.run.dt_s)):
        sim.step(commands=False)
    n = round(cfg.run.duration_s / cfg.run.dt_s)
    return [sim.step(close=i == n - 1).agents for i in range(n)]


def reference_transitions(steps: list[dict], spec: str, weights: RewardConfig) -> dict:
    """Transitions by a plain loop: each action row paired with its episode's next row."""
    last: dict[int, tuple] = {}
    out = {k: [] for k in ("obs", "action", "reward", "next_obs", "terminated", "truncated", "ep")}
    for rows in steps:
        obs = build_observation(rows, spec)
        for j, ep in enumerate(rows["episode_id"].tolist()):
            if ep in last:
                o, a = last.pop(ep)
                out["obs"].append(o)
                out["action"].append(a)
                out["reward"].append(
                    -weights.w_acce * abs(a)
                    - weights.w_rate * abs(rows["yaw_rate_radps"][j])
                    - weights.w_time * abs(rows["lateral_deviation_m"][j])
                )
                out["next_obs"].append(obs[j])
                fin = rows["final"][j]
                out["terminated"].append(fin and rows["terminated"][j])
                out["truncated"].append(fin and (rows["truncated"][j] or rows["aborted"][j]))
                out["ep"].append(ep)
            if not rows["final"][j]:
                last[ep] = (obs[j], rows["action_yaw_accel_radps2"][j])
    assert not last  # every logged episode ends with a final row
    return {k: np.asarray(v) for k, v in out.items()}


def sort_by_episode(t: dict, ep_key: str, obs_key: str = "obs") -> dict:
    order = np.lexsort((t[obs_key][:, 0], t[ep_key]))  # one row per (episode, step)
    return {k: v[order] for k, v in t.items()}


@pytest.mark.parametrize("spec", ["paper", "extended"])
def test_loader_rebuilds_the_simulators_transitions_bit_identically(tiny_dataset, spec):
    path = tiny_dataset(shards=2, seed=3)
    weights = RewardConfig()
    loaded, report = load_transitions([path], spec, weights)
    assert report.shards == 2 and report.recovered_shards == 0 and report.cut_episodes == 0
    for shard in (0, 1):
        ref = reference_transitions(in_memory_rows(3, shard), spec, weights)
        assert len(ref["action"]) > 200
        got = {
            split: {k: v[(v_ep >> 32 & 0xFFFFFF) == shard] for k, v in t.items()}
            for split, t in loaded.items()
            for v_ep in [t["episode_id"]]
        }
        merged = {k: np.concatenate([got["train"][k], got["eval"][k]]) for k in got["train"]}
        merged["episode_id"] &= 0xFFFFFFFF
        a = sort_by_episode(merged, "episode_id")
        b = sort_by_episode(ref, "ep")
        np.testing.assert_array_equal(a["episode_id"], b["ep"])
        np.testing.assert_array_equal(a["obs"], b["obs"])
        np.testing.assert_array_equal(a["next_obs"], b["next_obs"])
        np.testing.assert_array_equal(a["action"], b["action"].astype(np.float32))
        np.testing.assert_array_equal(a["reward"], b["reward"].astype(np.float32))
        np.testing.assert_array_equal(a["terminated"], b["terminated"])
        np.testing.assert_array_equal(a["truncated"], b["truncated"])


def test_rewards_equal_the_logged_components_with_the_simulators_weights(tiny_dataset):
    steps = in_memory_rows(0, 0)
    rows = {k: np.concatenate([s[k] for s in steps]) for k in steps[0]}
    t, waiting = pair_transitions(rows, "extended", RewardConfig())
    assert len(waiting) == 0
    acts = ~rows["final"]
    logged = (rows["r_acce"] + rows["r_rate"] + rows["r_time"])[acts]
    assert np.sort(t["reward"]) == pytest.approx(np.sort(logged.astype(np.float32)), abs=1e-6)
    # Another weighting from the same rows: only the time term.
    t2, _ = pair_transitions(rows, "extended", RewardConfig(w_acce=0.0, w_rate=0.0, w_time=1.0))
    assert np.sort(t2["reward"]) == pytest.approx(np.sort(rows["r_time"][acts] / 0.05), rel=1e-5)


def test_split_is_by_episode_and_deterministic(tiny_dataset):
    path = tiny_dataset(shards=2)
    a, _ = load_transitions([path], "extended", RewardConfig())
    b, _ = load_transitions([path], "extended", RewardConfig())
    np.testing.assert_array_equal(a["eval"]["episode_id"], b["eval"]["episode_id"])
    assert len(a["eval"]["action"]) > 0
    assert not set(a["train"]["episode_id"]) & set(a["eval"]["episode_id"])


def test_truncated_shard_is_read_up_to_its_complete_chunks(tiny_dataset, tmp_path):
    path = tiny_dataset("big", "run.worlds=16", "run.duration_s=80", shards=1)
    full, _ = load_transitions([path], "extended", RewardConfig())
    shard = next((path / "shards").glob("*.mcap"))
    data = shard.read_bytes()
    shard.write_bytes(data[: len(data) * 3 // 4])
    loaded, report = load_transitions([path], "extended", RewardConfig())
    assert report.recovered_shards == 1 and "recovered" in report.warnings[0]
    n_full = sum(len(t["action"]) for t in full.values())
    n_cut = sum(len(t["action"]) for t in loaded.values())
    assert 0 < n_cut < n_full
    assert report.cut_episodes > 0  # episodes running across the cut are reported


def test_pairing_does_not_depend_on_row_order():
    steps = in_memory_rows(1, 0)
    rows = {k: np.concatenate([s[k] for s in steps]) for k in steps[0]}
    shuffled = np.random.default_rng(0).permutation(len(rows["episode_id"]))
    a, _ = pair_transitions(rows, "extended", RewardConfig())
    b, _ = pair_transitions({k: v[shuffled] for k, v in rows.items()}, "extended", RewardConfig())
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], key)
