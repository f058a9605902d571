"""The agent's model file, `model.zip`: stable-baselines3's format with no pickle in it, written
reproducibly and read without unpickling anything.

SB3 stores a model's Python objects (policy class and kwargs, spaces, schedules, buffers) as cloudpickle
entries of the zip's `data` JSON, and `PPO.load` unpickles them: a crafted file runs code. Here those
entries are left out when a model is saved, and rebuilt on load from the plain-JSON run record the
agent stage writes (`maze_run`: dataset, reward, checkpoint spacing, the policy params, the goal's
size, the PPO schedules), handed to SB3 as `custom_objects` (which it then never unpickles). A file
with any pickled entry is refused. The weights (`*.pth`) SB3 reads with `torch.load(weights_only=True)`.
"""

from __future__ import annotations

import io
import json
import zipfile
from collections import deque
from pathlib import Path

import numpy as np
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import DictRolloutBuffer
from stable_baselines3.common.utils import FloatSchedule, LinearSchedule

from stages.agent.policy import FlooredPolicy, GridGoalExtractor
from stages.atomic import atomic_path
from stages.errors import BadFileError, InputError, MissingFileError
from stages.params import AgentParams, PolicyParams, TaskParams
from stages.world.batched import ACTION_SETS

#: The pickled entries of an SB3 PPO save: left out of our files, rebuilt by `rebuilt_objects` on load.
PICKLED = frozenset({
    "policy_class", "policy_kwargs", "learning_rate", "lr_schedule", "clip_range", "observation_space",
    "action_space", "rollout_buffer_class", "_last_obs", "_last_episode_starts", "ep_info_buffer",
    "ep_success_buffer",
})  # fmt: skip


class AgentModelError(InputError, ValueError):
    """A model file that is not an agent of this project, or not of this dataset, reward and checkpoint spacing."""


def policy_kwargs(policy: PolicyParams, bf16: bool) -> dict:
    """SB3's policy_kwargs of our policy network (the same in training and loading)."""
    return {
        "features_extractor_class": GridGoalExtractor,
        "features_extractor_kwargs": {
            "net": policy.net,
            "channels": policy.channels,
            "hidden": policy.hidden,
            "goal_features": policy.goal_features,
            "goal_input": policy.goal_input,
            "goal_norm": policy.goal_norm,
            "view": policy.view,
            "bf16": bf16,
        },  # fmt: skip
        "normalize_images": False,  # the grid holds category codes, not pixels
        "net_arch": list(policy.net_arch),
        "action_floor": policy.action_floor,
    }


def schedules(params: AgentParams) -> dict:
    """PPO's schedules: the learning rate decayed linearly to 0 (the paper), the clip range constant."""
    lr = LinearSchedule(params.learning_rate, 0.0, 1.0)
    return {"learning_rate": lr, "lr_schedule": FloatSchedule(lr), "clip_range": FloatSchedule(params.clip_range)}


#: The task's reward rule, recorded where not the default (`run_record`) so that a model is evaluated under
#: the rule it was trained with, whatever params.yaml the evaluate stage reads.
RULE = ("tau", "tau_fraction", "embedding_norm", "window", "shaping", "shaping_per_step", "goal_checkpoints",
        "time_limit", "goal_reward")  # fmt: skip
#: What `maze_run` holds (`run_record`), and what a file must have to be read back.
RUN_KEYS = ("dataset", "grid_size", "reward", "checkpoint_every", "policy", "bf16", "goal_dim", "learning_rate",
            "clip_range")  # fmt: skip


def run_record(
    dataset: str, grid_size: int, reward: str, every: int, params: AgentParams, bf16: bool, goal_dim,
    task: TaskParams,
):  # fmt: skip
    """What `maze_run` holds: plain JSON, enough to rebuild every pickled entry of the model file, with
    what of `task` the policy sees and does (`observe_state`, `observe_action`, `goal_frame`, `actions`)
    and, under `task`, the rule's options that are not the defaults (`RULE`). Files from before an option
    lack its key, meaning no (all); all but `observe_state` (and the policy's `view`) are written only when
    not so, so that a model of the paper's task has the same bytes as before the options."""
    policy = params.policy.model_dump(exclude={"view"} if params.policy.view == "grid" else None)
    rule = {k: getattr(task, k) for k in RULE if getattr(task, k) != TaskParams.model_fields[k].default}
    return {
        "dataset": dataset, "grid_size": grid_size, "reward": reward, "checkpoint_every": every,
        "policy": policy, "bf16": bf16, "goal_dim": goal_dim,
        "learning_rate": params.learning_rate, "clip_range": params.clip_range, "observe_state": task.observe_state,
        **({"observe_action": True} if task.observe_action else {}),
        **({"goal_frame": True} if task.goal_frame else {}),
        **({"actions": task.actions} if task.actions != "all" else {}),
        **({"task": rule} if rule else {}),
    }  # fmt: skip


def trained_task(task: TaskParams, run: dict) -> TaskParams:
    """`task` with what the model's policy sees and does as it was trained, and the reward rule it was
    trained under where its file records one (the rule's options it lacks were the defaults; a file
    without `task`: the paper's rule, or one written before the record, takes `task`'s);
    AgentModelError on a record that is not a valid task."""
    rule = run.get("task", {})
    if not isinstance(rule, dict) or set(rule) - set(RULE):
        raise AgentModelError(f"the model's task record {rule!r}: a dict of {list(RULE)} only")
    if "task" in run:
        rule = {**{k: TaskParams.model_fields[k].default for k in RULE}, **rule}
    update = {
        "observe_state": bool(run.get("observe_state")),
        "observe_action": bool(run.get("observe_action")),
        "goal_frame": bool(run.get("goal_frame")),
        "actions": run.get("actions", "all"),
        **rule,
    }
    try:
        return TaskParams.model_validate({**task.model_dump(), **update})
    except ValueError as e:  # pydantic's ValidationError is one
        raise AgentModelError(f"the model's task record is not a valid task: {' '.join(str(e).split())}") from None


def rebuilt_objects(run: dict) -> dict:
    """The pickled entries of a model file, rebuilt from its run record."""
    w = run["grid_size"]
    obs = {"grid": spaces.Box(0, 255, (3, w, w), dtype=np.uint8)}  # channels first, as SB3 transposed it
    if run["goal_dim"] is not None:
        obs["goal"] = spaces.Box(-np.inf, np.inf, (run["goal_dim"],), dtype=np.float32)
        if run.get("observe_state"):
            obs["state"] = obs["goal"]
        if run.get("goal_frame"):
            obs["goal_frame"] = obs["grid"]
    actions = len(ACTION_SETS[run.get("actions", "all")])
    if run.get("observe_action"):
        obs["action"] = spaces.Box(0.0, 1.0, (actions,), dtype=np.float32)
    agent = AgentParams(learning_rate=run["learning_rate"], clip_range=run["clip_range"])
    return {
        "policy_class": FlooredPolicy,
        "policy_kwargs": policy_kwargs(PolicyParams(**run["policy"]), run["bf16"]),
        **schedules(agent),
        "observation_space": spaces.Dict(obs),
        "action_space": spaces.Discrete(actions),
        "rollout_buffer_class": DictRolloutBuffer,
        "_last_obs": None,  # the env is reset before training goes on
        "_last_episode_starts": None,
        "ep_info_buffer": deque(maxlen=100),
        "ep_success_buffer": deque(maxlen=100),
    }


def save_model(model: PPO, path: Path) -> None:
    """model.zip, atomically, the same bytes for the same model in any process, resumed or not: without the
    wall-clock start time and the step count the last `learn` call began at (SB3's speed logging), then
    `reproducible_zip`."""
    raw = io.BytesIO()
    model.save(raw, exclude=["start_time", "_num_timesteps_at_start"])
    with atomic_path(path) as tmp:
        tmp.write_bytes(reproducible_zip(raw.getvalue()))


#: What a left-out entry says in our files' `data` JSON.
REBUILT = "rebuilt on load from maze_run (stages/agent/model_file.py)"


def reproducible_zip(saved: bytes) -> bytes:
    """An SB3 save with its pickled entries left out (`PICKLED`; any other is an error) and its zip entries
    dated 1980-01-01: the same bytes for the same model in any process."""
    out = io.BytesIO()
    with zipfile.ZipFile(io.BytesIO(saved)) as src, zipfile.ZipFile(out, "w") as dst:
        for entry in src.infolist():
            body = src.read(entry)
            if entry.filename == "data":
                data = json.loads(body)
                for key, value in data.items():
                    if _pickled(value):
                        if key not in PICKLED:
                            raise ValueError(f"model entry {key!r} is pickled and has no rebuild in model_file")
                        data[key] = REBUILT
                body = json.dumps(data, indent=1).encode()
            dst.writestr(zipfile.ZipInfo(entry.filename, date_time=(1980, 1, 1, 0, 0, 0)), body)
    return out.getvalue()


def _pickled(value) -> bool:
    return isinstance(value, dict) and ":serialized:" in value


def read_run_record(path: Path) -> dict:
    """A model file's run record, checked to be one this project wrote; nothing is unpickled."""
    path = Path(path)
    if not path.exists():
        raise MissingFileError(f"{path}: no agent model (run the agent stage first)")
    try:
        with zipfile.ZipFile(path) as z:
            data = json.loads(z.read("data"))
    except (zipfile.BadZipFile, KeyError, ValueError, OSError) as e:
        raise BadFileError(f"{path}: not a stable-baselines3 model file ({type(e).__name__}: {e})") from None
    if not isinstance(data, dict):
        raise BadFileError(f"{path}: not a stable-baselines3 model file (its data entry is not a JSON object)")
    pickled = sorted(k for k, v in data.items() if _pickled(v))
    if pickled:
        raise AgentModelError(f"{path}: carries pickled entries {pickled} (code that loading would run): refused")
    run = data.get("maze_run")
    if not isinstance(run, dict) or any(k not in run for k in RUN_KEYS):
        raise AgentModelError(f"{path}: not an agent model of this project (no complete maze_run record; "
                              "models written before this check was added need retraining)")  # fmt: skip
    return run


def load_model(path: Path, env=None, device: str = "cpu", expect: dict | None = None) -> PPO:
    """A model file as PPO, with `env` attached where given (its spaces must be the model's); with `expect`
    ({record key: value}), AgentModelError unless the file's run record has those values."""
    run = read_run_record(path)
    wrong = {k: (run.get(k), v) for k, v in (expect or {}).items() if run.get(k) != v}
    if wrong:
        said = ", ".join(f"{k} {got!r} (expected {exp!r})" for k, (got, exp) in wrong.items())
        raise AgentModelError(f"{path}: a model trained with {said}")
    try:
        objects = rebuilt_objects(run)
    except (TypeError, ValueError, KeyError) as e:
        raise AgentModelError(f"{path}: its maze_run record does not rebuild the model ({e})") from None
    try:
        return PPO.load(path, env=env, device=device, custom_objects=objects)
    except (RuntimeError, ValueError, KeyError, AssertionError, zipfile.BadZipFile, EOFError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise AgentModelError(f"{path}: does not load as this run's model ({first})") from None
