"""Model files run no code when loaded: crafted pickles are refused before anything is unpickled, broken
files give one line naming the file, and a loaded model acts as the saved one."""

import base64
import io
import json
import pickle
import zipfile

import numpy as np
import pytest
import torch
from tiny import write_encoder

from stages.agent.model_file import AgentModelError, load_model
from stages.agent.resume import load_resume
from stages.agent.train import make_env, make_ppo, run_agent
from stages.errors import BadFileError
from stages.params import AgentParams, PolicyParams, TaskParams

AGENT = AgentParams(
    total_timesteps=64, n_envs=2, n_steps=32, n_minibatches=2, n_epochs=1, save_every=1,
    policy=PolicyParams(channels=[4, 8], hidden=16, goal_features=8, net_arch=[16]),
)  # fmt: skip
TASK = TaskParams(time_limit=20)


class Payload:
    """Unpickling this writes a marker file: what a hostile model file would do."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


@pytest.fixture(scope="module")
def trained(demos_dirs, tmp_path_factory):
    ds, demos = demos_dirs[8]
    root = tmp_path_factory.mktemp("model_file")
    encoder = write_encoder(root / "tdc.safetensors", "tdc", 8, 8)
    run_agent("tiny8", ds, "tdc", 4, TASK, AGENT, demos, encoder, root / "model.zip", root / "rep")
    return ds, demos, encoder, root / "model.zip"


def rewrite(src, dst, change):
    """A copy of model file `src` with its data JSON changed by `change(data)`."""
    with zipfile.ZipFile(src) as z, zipfile.ZipFile(dst, "w") as out:
        for entry in z.infolist():
            body = z.read(entry)
            if entry.filename == "data":
                data = json.loads(body)
                change(data)
                body = json.dumps(data).encode()
            out.writestr(entry, body)
    return dst


@pytest.mark.parametrize("key", ["lr_schedule", "policy_class", "smuggled"])
def test_a_pickle_bearing_model_file_is_refused_and_runs_nothing(trained, tmp_path, key):
    marker = tmp_path / "pwned"
    serialized = base64.b64encode(pickle.dumps(Payload(marker))).decode()
    crafted = rewrite(trained[3], tmp_path / "model.zip", lambda d: d.update({key: {":serialized:": serialized}}))
    with pytest.raises(AgentModelError, match=rf"model\.zip: carries pickled entries \['{key}'\].*refused"):
        load_model(crafted)
    assert not marker.exists()
    pickle.loads(base64.b64decode(serialized))  # the payload is live: unpickled, it does write the marker
    assert marker.exists()


def test_a_pickle_bearing_resume_folder_is_refused_and_runs_nothing(trained, tmp_path):
    ds, demos, encoder, model = trained
    marker = tmp_path / "pwned"
    serialized = base64.b64encode(pickle.dumps(Payload(marker))).decode()
    folder = tmp_path / ".resume"
    folder.mkdir()
    rewrite(model, folder / "model.zip", lambda d: d.update({"lr_schedule": {":serialized:": serialized}}))
    (folder / "state.json").write_text(json.dumps({"fingerprint": "this run", "rows": [], "spent": {}}))
    env = make_env(ds, "tdc", 4, TASK, 2, demos, encoder)
    with pytest.raises(AgentModelError, match=r"\.resume/model\.zip: carries pickled entries"):
        load_resume(folder, "this run", env, "cpu")
    assert not marker.exists()


@pytest.mark.parametrize(
    "content, message",
    [(b"", "not a stable-baselines3 model file"), (b"\x00garbage" * 50, "not a stable-baselines3 model file")],
)
def test_a_broken_model_file_is_one_line_naming_it(trained, tmp_path, content, message):
    bad = tmp_path / "model.zip"
    bad.write_bytes(content)
    with pytest.raises(BadFileError, match=rf"{bad}: {message}") as err:
        load_model(bad)
    assert "\n" not in str(err.value)
    half = tmp_path / "half.zip"
    half.write_bytes(trained[3].read_bytes()[: trained[3].stat().st_size // 2])  # a truncated copy
    with pytest.raises(BadFileError, match=r"half\.zip: not a stable-baselines3 model file"):
        load_model(half)


def test_a_model_without_its_run_record_is_refused(trained, tmp_path):
    crafted = rewrite(trained[3], tmp_path / "model.zip", lambda d: d.pop("maze_run"))
    with pytest.raises(AgentModelError, match="not an agent model of this project"):
        load_model(crafted)


def test_the_loaded_model_acts_as_the_saved_one(trained):
    ds, demos, encoder, model_path = trained
    env = make_env(ds, "tdc", 4, TASK, 2, demos, encoder)
    loaded = load_model(model_path, env=env)
    fresh = make_ppo(env, AGENT)
    assert type(loaded.policy) is type(fresh.policy) and loaded.observation_space == fresh.observation_space
    assert loaded.lr_schedule(1.0) == fresh.lr_schedule(1.0) and loaded.clip_range(0.5) == fresh.clip_range(0.5)
    with zipfile.ZipFile(model_path) as z:
        saved = torch.load(io.BytesIO(z.read("policy.pth")), weights_only=True)
    state = loaded.policy.state_dict()
    assert state.keys() == saved.keys() and all(torch.equal(state[k], saved[k]) for k in saved)
    obs = env.reset()
    a, _ = loaded.predict(obs, deterministic=True)
    b, _ = load_model(model_path).predict(obs, deterministic=True)  # without an env too
    assert np.array_equal(a, b)
