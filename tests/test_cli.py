"""The commands as a user runs them: simulate → train → evaluate, the pipeline, and bad input."""

import json
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from lcpipe.cli import app

ROOT = Path(__file__).parents[1]
TINY_SIM = [
    "--set", "run.worlds=4",
    "--set", "run.warmup_s=30",
    "--set", "lane_change.command_rate_per_s=0.1",
]  # fmt: skip
TINY_EVAL = [
    "--set", "scenarios=[{name='paper'}]",
    "--set", "worlds=2",
    "--set", "shards=1",
    "--set", "metrics.bootstrap_resamples=100",
    "--episodes", "4",
]  # fmt: skip

runner = CliRunner()


def invoke(*args: str):
    result = runner.invoke(app, [str(a) for a in args])
    return result


def assert_one_line_error(result, *fragments: str) -> None:
    assert result.exit_code == 1, result.output
    assert "Traceback" not in result.output
    text = " ".join(result.output.split())
    for fragment in fragments:
        assert fragment in text, text


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny dataset and a run trained on it for a few steps, through the CLI."""
    tmp = tmp_path_factory.mktemp("cli")
    dataset, run = tmp / "ds", tmp / "run"
    sim = invoke(
        "simulate", "--config", ROOT / "configs/paper.toml", "--out", dataset,
        "--duration-s", 20, "--shards", 2, "--workers", 1, "--explore-noise", 0.05, *TINY_SIM,
    )  # fmt: skip
    assert sim.exit_code == 0, sim.output
    assert "lane changes completed" in sim.output
    train = invoke(
        "train", "--from-logs", dataset, "--config", ROOT / "configs/train/extended_offline.toml",
        "--out", run, "--set", "steps=40", "--set", "checkpoint_interval=20",
    )  # fmt: skip
    assert train.exit_code == 0, train.output
    return dataset, run


def test_simulate_train_evaluate(trained, tmp_path):
    dataset, run = trained
    manifest = json.loads((dataset / "manifest.json").read_text())
    assert len(manifest["shards"]) == 2
    assert (run / "checkpoints" / "last").is_file()
    assert (run / "datasets.json").is_file()
    out = tmp_path / "results"
    result = invoke(
        "evaluate", run, "--baselines", "pd", "--config", ROOT / "configs/eval/paper.toml",
        "--out", out, "--workers", 1, *TINY_EVAL,
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    for name in ("summary.md", "summary.csv", "summary.parquet", "episodes.parquet"):
        assert (out / name).is_file()
    summary = (out / "summary.md").read_text()
    assert "| pd | paper |" in summary and "run@40 | paper" in summary
    assert (out / "plots" / "trajectories_paper.png").stat().st_size > 10_000
    assert (out / "plots" / "training_run.png").is_file()
    # The same metrics straight from a logged dataset.
    logs = invoke("evaluate", "--logs", dataset, "--out", tmp_path / "logs")
    assert logs.exit_code == 0, logs.output
    assert "| pd | ds |" in (tmp_path / "logs" / "summary.md").read_text()


def test_same_seeds_give_the_same_table(trained, tmp_path):
    _, run = trained
    tables = []
    for k in range(2):
        out = tmp_path / f"r{k}"
        args = ["--baselines", "pd", "--config", ROOT / "configs/eval/paper.toml", "--out", out]
        result = invoke("evaluate", run, *args, "--workers", 1, *TINY_EVAL)
        assert result.exit_code == 0, result.output
        tables.append((out / "summary.csv").read_text())
    assert tables[0] == tables[1]


def test_pipeline_end_to_end(tmp_path, monkeypatch):
    config = tmp_path / "tiny.toml"
    config.write_text(
        f"""
name = "tiny"
scenario = "{ROOT / "configs/paper.toml"}"
train = "{ROOT / "configs/train/extended_offline.toml"}"
evaluate = "{ROOT / "configs/eval/paper.toml"}"
baselines = ["pd"]
train_overrides = ["steps=30"]
evaluate_overrides = ["lane_changes=4", "worlds=2", "shards=1", "scenarios=[{{name='paper'}}]",
                      "metrics.bootstrap_resamples=100"]
[simulate]
shards = 1
duration_s = 20.0
worlds = 4
command_rate_per_s = 0.1
"""
    )
    monkeypatch.chdir(tmp_path)
    result = invoke("pipeline", "--config", config, "--workers", 1)
    assert result.exit_code == 0, result.output
    assert (tmp_path / "results" / "tiny" / "summary.md").is_file()
    assert "results: results/tiny" in result.output


def test_missing_checkpoint_is_a_one_line_error(tmp_path):
    result = invoke("evaluate", tmp_path / "nope", "--out", tmp_path / "r")
    assert_one_line_error(result, "nope", "checkpoint not found")


def test_dataset_without_agent_messages(tmp_path):
    dataset = tmp_path / "quiet"
    sim = invoke(
        "simulate", "--out", dataset, "--duration-s", 5, "--shards", 1, "--workers", 1,
        "--set", "run.worlds=2", "--set", "run.warmup_s=5",
        "--set", "lane_change.command_rate_per_s=0",
    )  # fmt: skip
    assert sim.exit_code == 0, sim.output
    assert_one_line_error(invoke("evaluate", "--logs", dataset), "quiet", "no agent messages")
    train = invoke("train", "--from-logs", dataset, "--out", tmp_path / "run")
    assert_one_line_error(train, "quiet", "no lane-change transitions")


def test_checkpoint_with_another_observation_spec_is_refused(trained, tmp_path):
    _, run = trained
    step = (run / "checkpoints" / "last").read_text().strip()
    meta_path = run / "checkpoints" / step / "meta.json"
    meta = json.loads(meta_path.read_text())
    meta["observation_fields"] = [*meta["observation_fields"][:-1], "lane_offset_m"]
    bad = tmp_path / "bad"
    (bad / "checkpoints" / step).mkdir(parents=True)
    for f in (run / "checkpoints" / step).iterdir():
        (bad / "checkpoints" / step / f.name).write_bytes(f.read_bytes())
    (bad / "checkpoints" / step / "meta.json").write_text(json.dumps(meta))
    (bad / "checkpoints" / "last").write_text(step)
    result = invoke("evaluate", bad, "--out", tmp_path / "r")
    assert_one_line_error(result, "meta.json", "observation_fields", "do not match")


@pytest.mark.parametrize(
    "args, fragments",
    [
        (["simulate", "--set", "traffic.departure_interval_s=[10,5]"], ["lower bound"]),
        (["simulate", "--set", "road.lane_widht_m=3.5"], ["road.lane_widht_m", "unknown key"]),
        (["train", "--config", "nope.toml"], ["nope.toml", "not found"]),
        (["train", "--from-logs", "no/such/dataset"], ["no/such/dataset"]),
        (["train", "no/such/dataset"], ["no/such/dataset", "--from-logs"]),
    ],
)
def test_bad_input_gives_one_line_errors(tmp_path, args, fragments):
    result = invoke(*args, "--out", tmp_path / "out")
    assert_one_line_error(result, *fragments)


def test_simulate_refuses_to_overwrite_a_dataset(trained):
    dataset, _ = trained
    result = invoke("simulate", "--out", dataset, "--duration-s", 1, *TINY_SIM)
    assert_one_line_error(result, str(dataset))


def test_config_show_prints_the_resolved_config():
    result = invoke(
        "config", "show", "--config", ROOT / "configs/paper.toml", "--set", "run.worlds=3"
    )
    assert result.exit_code == 0 and "worlds = 3" in result.output


def test_all_checkpoints_of_a_run_give_a_learning_curve(trained, tmp_path):
    _, run = trained
    out = tmp_path / "curve"
    result = invoke(
        "evaluate", run, "--all-checkpoints", "--baselines", "", "--out", out, "--workers", 1,
        "--config", ROOT / "configs/eval/paper.toml", *TINY_EVAL,
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    curve = (out / "learning_curve.md").read_text()
    assert "run@20" in curve and "run@40" in curve


def test_a_pointer_file_names_its_checkpoint_and_duplicates_are_evaluated_once(trained):
    from lcpipe.eval.evaluate import resolve_policies

    _, run = trained
    policies = resolve_policies([run, run / "checkpoints" / "last"], [])
    assert [p.label for p in policies] == ["run@40"]
    (run / "checkpoints" / "best").write_text("step_0000000020\n")
    policies = resolve_policies([run, run / "checkpoints" / "best"], [])
    assert [p.label for p in policies] == ["run@40", "run@20"]


def test_train_from_logs_takes_several_datasets_after_one_flag(trained, tmp_path):
    dataset, _ = trained
    copy = tmp_path / "copy"
    shutil.copytree(dataset, copy)
    result = invoke(
        "train", "--from-logs", dataset, copy, "--config",
        ROOT / "configs/train/extended_offline.toml", "--out", tmp_path / "run",
        "--set", "steps=10",
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    record = json.loads((tmp_path / "run" / "datasets.json").read_text())
    assert record["datasets"] == [str(dataset), str(copy)]
