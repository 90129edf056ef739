"""Training configs: the shipped files load, the paper's values are the paper's."""

from __future__ import annotations

from pathlib import Path

import pytest

from lcpipe.config import load, to_toml
from lcpipe.errors import ConfigError
from lcpipe.rl.config import TrainConfig

CONFIGS = Path(__file__).resolve().parents[2] / "configs" / "train"


def test_paper_config_holds_the_papers_hyperparameters() -> None:
    cfg = load(TrainConfig, CONFIGS / "paper.toml")
    assert cfg.steps == 40_000 and cfg.optim.lr == 0.01 and cfg.gamma == 0.9
    assert cfg.observation == "paper"
    assert (cfg.network.hidden_ac, cfg.network.hidden_b) == (100, 150)
    assert (cfg.reward.w_acce, cfg.reward.w_rate, cfg.reward.w_time) == (1.0, 1.0, 0.05)
    assert cfg.offline.behaviour_constraint == 0.0
    assert cfg == TrainConfig()  # the defaults are the paper's


def test_extended_configs_load() -> None:
    cfg = load(TrainConfig, CONFIGS / "extended.toml")
    assert cfg.observation == "extended" and cfg.name == "extended"
    offline = load(TrainConfig, CONFIGS / "extended_offline.toml")
    assert offline.offline.behaviour_constraint > 0 and offline.observation == "extended"


def test_unknown_keys_and_bad_values_are_refused() -> None:
    with pytest.raises(ConfigError, match=r"optim\.learning_rate.*unknown key"):
        load(TrainConfig, None, ["optim.learning_rate=0.1"])
    with pytest.raises(ConfigError, match=r"target\.kind = 'hard'"):
        load(TrainConfig, None, ["target.kind=hard"])
    with pytest.raises(ConfigError, match=r"gamma = 1\.5: must be <= 1"):
        load(TrainConfig, None, ["gamma=1.5"])


def test_round_trips_through_toml(tmp_path: Path) -> None:
    cfg = load(TrainConfig, CONFIGS / "extended.toml", ["optim.lr=0.001"])
    path = tmp_path / "c.toml"
    path.write_text(to_toml(cfg))
    assert load(TrainConfig, path) == cfg
