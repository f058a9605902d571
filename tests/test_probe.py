"""The probe runner (stages/probe.py): one tiny run into a run folder that `stages/runs.py` reads, its
overrides applied and recorded; a bad override fails naming the key before anything is trained."""

import json
from pathlib import Path

import pytest
import yaml
from tiny import AGENT, DATASET, tiny_params, write_demos, write_encoder

from stages.params import ParamsError
from stages.probe import apply_overrides, machine, run_probe, variant_of
from stages.runs import run_row


@pytest.fixture
def repo(tmp_path, monkeypatch):
    """A working directory with the tiny dataset's demos at data/demos/tiny and a params.yaml for it."""
    write_demos(tmp_path / "data/demos", "tiny", DATASET)
    params = tiny_params({"tiny": DATASET.model_dump()})
    params["agent"].update(datasets=["tiny"], heldout_mazes=2)
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_a_probe_writes_a_run_folder_with_its_overrides(repo):
    encoder = write_encoder(repo / "tdc.safetensors", "tdc", 8, 8)
    folder = repo / "exp/tiny/tdc/time_limit_seed1"
    sets = ["agent.seed=1", "task.time_limit=20", "task.window=2"]
    info = run_probe("tiny", "tdc", folder, sets, repo / "params.yaml", encoder)
    assert info["variant"] == "time_limit" and info["seed"] == 1
    assert info["overrides"] == {"agent.seed": 1, "task.time_limit": 20, "task.window": 2}
    assert json.loads((folder / "run.json").read_text()) == info
    ran = yaml.safe_load((folder / "params.yaml").read_text())
    assert ran["task"]["time_limit"] == 20 and ran["agent"]["seed"] == 1
    assert json.loads((folder / "agent/metrics.json").read_text())["timesteps"] >= AGENT.total_timesteps
    for name in ("eval/metrics.json", "stall.json", "model.zip"):
        assert (folder / name).exists(), name
    row = run_row(folder)
    assert (row["variant"], row["seed"], row["encoder_md5"]) == ("time_limit", 1, info["encoder_md5"])
    # Again with the same arguments: the finished run is not trained again.
    before = (folder / "model.zip").stat().st_mtime_ns
    run_probe("tiny", "tdc", folder, sets, repo / "params.yaml", encoder)
    assert (folder / "model.zip").stat().st_mtime_ns == before
    # With another encoder it is.
    other = write_encoder(repo / "tdc4.safetensors", "tdc", 8, 4)
    assert run_probe("tiny", "tdc", folder, sets, repo / "params.yaml", other)["encoder_md5"] != info["encoder_md5"]
    assert (folder / "model.zip").stat().st_mtime_ns != before


@pytest.mark.parametrize(
    "override, named",
    [("agent.sede=1", "unknown key.*sede"), ("agnt.seed=1", "section agnt"), ("agent.seed", "key=value"),
     ("agent.policy.view.x=1", "section agent.policy.view")],
)  # fmt: skip
def test_a_bad_override_names_the_key_and_writes_nothing(repo, override, named):
    with pytest.raises(ParamsError, match=named):
        run_probe("tiny", "sparse", repo / "exp/run", [override], repo / "params.yaml")
    assert not (repo / "exp").exists()


def test_a_missing_params_file_is_named(repo):
    with pytest.raises(ParamsError, match="nope.yaml: parameters file not found"):
        run_probe("tiny", "sparse", repo / "exp/run", [], repo / "nope.yaml")
    assert not (repo / "exp").exists()


def test_a_wrong_value_fails_validation_before_anything_is_written(repo):
    with pytest.raises(ParamsError, match="view"):
        run_probe("tiny", "sparse", repo / "exp/run", ["agent.policy.view=sideways"], repo / "params.yaml")
    assert not (repo / "exp").exists()


def test_overrides_and_variants():
    raw = {"agent": {"seed": 0, "policy": {"view": "grid"}}}
    assert apply_overrides(raw, ["agent.policy.view=egocentric", "agent.seed=2"]) == {
        "agent.policy.view": "egocentric", "agent.seed": 2}  # fmt: skip
    assert raw == {"agent": {"seed": 2, "policy": {"view": "egocentric"}}}
    assert apply_overrides(raw, ["agent.policy.hidden=32"]) == {"agent.policy.hidden": 32}  # a key params.yaml lacks
    assert variant_of(Path("x/egocentric_action_seed12")) == "egocentric_action" and variant_of(Path("a_b")) == "a_b"


def test_the_machine_names_the_cpu_family_and_model(tmp_path):
    cpu = "processor\t: {}\nvendor_id\t: AuthenticAMD\ncpu family\t: 23\nmodel\t\t: 1\nmodel name\t: AMD EPYC\n\n"
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text(cpu.format(0) + cpu.format(1))
    assert machine(cpuinfo).startswith("2 × AMD EPYC (family 23, model 1), ")
    cpuinfo.write_text("processor\t: 0\nmodel name\t: Some CPU\n")  # no family line (not x86): the name alone
    assert machine(cpuinfo).startswith("1 × Some CPU, ")
