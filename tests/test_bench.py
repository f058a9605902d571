"""The PPO benchmark runs from a fresh clone: tiny params, the 16×16 demos and no trained TDC (its random-
weights fallback), scratch files in a temporary folder."""

import yaml

from stages.bench.ppo import bench_ppo
from stages.demos import run_demos
from stages.params import DatasetParams, DemosParams


def test_bench_ppo_runs_without_a_trained_encoder(tmp_path, monkeypatch, capsys):
    params = yaml.safe_load(open("params.yaml"))
    tiny = {"grid_size": 16, "mazes": 3, "min_rooms": 3, "max_rooms": 6, "seed": 9}
    params["datasets"] = {"maze16_10k": tiny}
    params["tdc_by_dataset"] = {"maze16_10k": {}}
    params["agent"].update(datasets=["maze16_10k"], n_steps=8, n_minibatches=2, n_epochs=1, threads=1)
    params["tdc"].update(channels=4, embedding_dim=8)
    run_demos(
        DatasetParams(**tiny), DemosParams(image_mazes=0), tmp_path / "data/demos/maze16_10k", tmp_path / "d.json"
    )
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    monkeypatch.chdir(tmp_path)
    bench_ppo(1, ours_steps=256, reference_steps=128)
    out = capsys.readouterr().out
    assert "reference: minigrid DummyVecEnv" in out and "ours: sequence task, tdc reward, patch net" in out
    assert not (tmp_path / "data/encoders").exists()  # the random encoder went to a temporary folder
