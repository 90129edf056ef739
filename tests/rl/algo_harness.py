"""One harness for every learner (after d3rlpy's algo_test): fit a few steps, predict, save,
load, predict again, and compare."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from lcpipe.observation import spec_fields
from lcpipe.rl import ArraySource, LearnedPolicy, TrainConfig, load_checkpoint, train


def fit_predict_save_load(
    cfg: TrainConfig, arrays: dict, run_dir: Path, n_predict: int = 64
) -> tuple[np.ndarray, LearnedPolicy]:
    """Train on ``arrays``; check the checkpoint reproduces the trained model exactly."""
    result = train(cfg, ArraySource(arrays, dataset_ids=("synthetic@1",)), run_dir)
    obs = torch.from_numpy(np.asarray(arrays["obs"][:n_predict], dtype=np.float32))
    terminal = torch.zeros(len(obs))
    terminal[::2] = 1.0
    with torch.no_grad():
        before = result.model.heads(obs, terminal)
    ckpt = load_checkpoint(run_dir)  # via runs/<name>/checkpoints/last
    assert ckpt.path == result.checkpoint
    assert ckpt.step == cfg.steps
    with torch.no_grad():
        after = ckpt.model.heads(obs, terminal)
    for name, a, b in zip(before._fields, before, after, strict=True):
        assert torch.equal(a, b), f"{name} differs after save/load"
    policy = LearnedPolicy(ckpt.model, cfg.observation)
    fields = {
        name: arrays["obs"][:n_predict, i] for i, name in enumerate(spec_fields(cfg.observation))
    }
    actions = policy.act(fields)
    assert actions.dtype == np.float64 and actions.shape == (len(obs),)
    # the policy computes only B's units: equal up to float32 summation order
    np.testing.assert_allclose(actions, before.B.double().numpy(), rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(actions, policy.act(fields))
    return actions, policy
