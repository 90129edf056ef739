"""Config: unknown keys, wrong types, out-of-range values and overrides give one-line errors."""

from pathlib import Path

import pytest

from lcpipe import config
from lcpipe.config import ScenarioConfig
from lcpipe.errors import ConfigError


def write(tmp_path, text):
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    return path


def test_paper_config_matches_the_paper():
    cfg = config.load(ScenarioConfig, Path(__file__).parents[1] / "configs" / "paper.toml")
    assert (cfg.road.n_lanes, cfg.road.length_m, cfg.road.lane_width_m) == (3, 1000.0, 3.75)
    assert cfg.traffic.departure_interval_s == (5.0, 10.0)
    assert cfg.traffic.desired_speed_kmh == (80.0, 120.0)
    assert cfg.run.dt_s == 0.1
    assert (cfg.reward.w_acce, cfg.reward.w_rate, cfg.reward.w_time) == (1.0, 1.0, 0.05)


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("[traffic]\ndeparture_intervall_s = [5, 10]\n", "traffic.departure_intervall_s"),
        ("[road]\nn_lanes = 'three'\n", "road.n_lanes = 'three': must be an integer"),
        ("[road]\nlane_width_m = -1.0\n", "road.lane_width_m = -1.0: must be >= 2.0"),
        ("[traffic]\ndesired_speed_kmh = [120, 80]\n", "lower bound must not exceed upper"),
        ("[idm]\nmodel = 'gipps'\n", "idm.model = 'gipps': must be one of"),
        ("[road\n", "not valid TOML"),
    ],
)
def test_bad_values_name_file_key_and_value(tmp_path, text, fragment):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        config.load(ScenarioConfig, path)
    message = str(err.value)
    assert str(path) in message and fragment in message
    assert "\n" not in message


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        config.load(ScenarioConfig, tmp_path / "nope.toml")


def test_dotted_overrides_are_validated_like_file_values(tmp_path):
    path = write(tmp_path, "[traffic]\ndeparture_interval_s = [5, 10]\n")
    cfg = config.load(ScenarioConfig, path, ["traffic.departure_interval_s=[4,8]", "run.worlds=8"])
    assert cfg.traffic.departure_interval_s == (4.0, 8.0) and cfg.run.worlds == 8
    cfg = config.load(ScenarioConfig, path, ["behaviour.policy=quintic"])  # bare word → string
    assert cfg.behaviour.policy == "quintic"
    with pytest.raises(ConfigError, match=r"run.worlds = 0: must be >= 1"):
        config.load(ScenarioConfig, path, ["run.worlds=0"])
    with pytest.raises(ConfigError, match="expected KEY=VALUE"):
        config.load(ScenarioConfig, path, ["run.worlds"])


def test_dumped_config_loads_back_identically(tmp_path):
    cfg = config.load(
        ScenarioConfig, None, ["road.curves=[{start_m=100, length_m=200, radius_m=-400}]"]
    )
    path = write(tmp_path, config.to_toml(cfg))
    again = config.load(ScenarioConfig, path)
    assert again == cfg
    assert config.config_hash(again) == config.config_hash(cfg)
