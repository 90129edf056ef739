"""Checkpoints: self-describing, safetensors only, refused with a one-line error when broken."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from lcpipe.errors import CheckpointError
from lcpipe.observation import OBSERVATION_SPECS
from lcpipe.rl import ArraySource, LearnedPolicy, load_checkpoint, train
from lcpipe.rl.checkpoint import save_checkpoint
from lcpipe.rl.qnet import QNetwork

from .algo_harness import fit_predict_save_load
from .conftest import make_config, synthetic_arrays


@pytest.mark.parametrize("spec", ["paper", "extended"])
def test_fit_save_load_predict(tmp_path: Path, spec: str) -> None:
    dim = len(OBSERVATION_SPECS[spec])
    cfg = make_config(observation=spec, steps=20, checkpoint_interval=10)
    fit_predict_save_load(cfg, synthetic_arrays(dim=dim), tmp_path / "run")


def test_paper_sized_network_round_trips(tmp_path: Path) -> None:
    cfg = make_config(steps=5, network__hidden_ac=100, network__hidden_b=150)
    fit_predict_save_load(cfg, synthetic_arrays(), tmp_path / "run")


def _saved(tmp_path: Path) -> Path:
    cfg = make_config()
    torch.manual_seed(0)
    model = QNetwork(8, cfg.network)
    model.set_normalization(np.arange(8), np.full(8, 2.0))
    return save_checkpoint(tmp_path / "checkpoints", 7, cfg, model, dataset_ids=("d@1",))


def test_load_resolves_step_folder_checkpoints_folder_and_run_folder(tmp_path: Path) -> None:
    step_dir = _saved(tmp_path)
    for path in (step_dir, tmp_path / "checkpoints", tmp_path):
        ckpt = load_checkpoint(path)
        assert ckpt.path == step_dir and ckpt.step == 7
    assert ckpt.meta["dataset_ids"] == ["d@1"]
    torch.testing.assert_close(ckpt.model.obs_mean, torch.arange(8.0))
    torch.testing.assert_close(ckpt.model.obs_std, torch.full((8,), 2.0))


def _one_line(exc: pytest.ExceptionInfo) -> str:
    msg = str(exc.value)
    assert "\n" not in msg
    return msg


def test_missing_checkpoint(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError) as exc:
        load_checkpoint(tmp_path / "nope")
    assert str(tmp_path / "nope") in _one_line(exc) and "not found" in str(exc.value)
    with pytest.raises(CheckpointError, match="not a checkpoint"):
        load_checkpoint(tmp_path)


@pytest.mark.parametrize(
    "damage",
    ["truncate_weights", "drop_weights", "bad_json", "bad_config", "wrong_shape", "bad_pointer"],
)
def test_corrupt_checkpoint(tmp_path: Path, damage: str) -> None:
    step_dir = _saved(tmp_path)
    weights, meta_path = step_dir / "model.safetensors", step_dir / "meta.json"
    meta = json.loads(meta_path.read_text())
    if damage == "truncate_weights":
        weights.write_bytes(weights.read_bytes()[:100])
    elif damage == "drop_weights":
        weights.unlink()
    elif damage == "bad_json":
        meta_path.write_text("{not json")
    elif damage == "bad_config":
        meta["config"]["optim"]["lr"] = "fast"
        meta_path.write_text(json.dumps(meta))
    elif damage == "wrong_shape":
        meta["obs_dim"] = 10
        meta_path.write_text(json.dumps(meta))
    elif damage == "bad_pointer":
        (tmp_path / "checkpoints" / "last").write_text("step_0000000099\n")
    with pytest.raises(CheckpointError) as exc:
        load_checkpoint(tmp_path)
    assert str(tmp_path) in _one_line(exc)


def test_unknown_format_version_is_refused(tmp_path: Path) -> None:
    step_dir = _saved(tmp_path)
    meta = json.loads((step_dir / "meta.json").read_text())
    meta["format_version"] = 99
    (step_dir / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="format version 99 is not supported"):
        load_checkpoint(step_dir)


def test_checkpoint_holds_no_pickle(tmp_path: Path) -> None:
    step_dir = _saved(tmp_path)
    assert sorted(p.name for p in step_dir.iterdir()) == [
        "meta.json",
        "model.safetensors",
        "train_state.safetensors",
    ]
    for f in step_dir.glob("*.safetensors"):
        header_len = int.from_bytes(f.read_bytes()[:8], "little")
        json.loads(f.read_bytes()[8 : 8 + header_len])  # safetensors: a JSON header + raw data


def test_learned_policy_from_checkpoint(tmp_path: Path) -> None:
    cfg = make_config(observation="extended", steps=10)
    arrays = synthetic_arrays(dim=10)
    train(cfg, ArraySource(arrays), tmp_path / "run")
    policy = LearnedPolicy.from_checkpoint(tmp_path / "run")
    assert policy.name == "learned:paper@10" and policy.spec == "extended"
    fields = {n: arrays["obs"][:5, i] for i, n in enumerate(OBSERVATION_SPECS["extended"])}
    fields["unused_field"] = np.zeros(5)
    actions = policy.act(fields)
    assert actions.dtype == np.float64 and actions.shape == (5,)
    assert np.all(np.abs(actions) <= cfg.network.a_max_radps2)
    empty = policy.act({n: np.zeros(0) for n in OBSERVATION_SPECS["extended"]})
    assert empty.shape == (0,)
    with pytest.raises(ValueError, match="has 8 fields"):
        LearnedPolicy(policy.model, "paper")
