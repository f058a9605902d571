"""The SB3 adapter: SB3's env checks, its auto-reset semantics, and a PPO smoke run."""

import gymnasium
import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.vec_env import VecCheckNan, VecMonitor

from stages.agent.vec_env import SB3VecEnv, SingleEnv
from stages.demos import run_demos
from stages.params import DatasetParams, DemosParams
from stages.task import MazeSequence, MazeSequenceEnv
from stages.world.batched import BatchedRoomsMazeEnv


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    root = tmp_path_factory.mktemp("demos")
    ds = DatasetParams(grid_size=8, mazes=4, min_rooms=1, max_rooms=2, seed=3)
    run_demos(ds, DemosParams(image_mazes=0), root / "d", root / "d.json")
    return MazeSequence.from_demos(root / "d", 8, 4)


def encoder(frames):
    z = frames.reshape(len(frames), -1).astype(np.float32)[:, :24]
    return z / (np.linalg.norm(z, axis=1, keepdims=True) + 1e-6)


def test_sb3_check_env_passes(sequence):
    check_env(SingleEnv(BatchedRoomsMazeEnv(num_envs=1, size=8, max_steps=20)), warn=True)
    check_env(SingleEnv(MazeSequenceEnv(sequence, 1, "embedding", encoder, time_limit=15)), warn=True)
    check_env(SingleEnv(MazeSequenceEnv(sequence, 1, "sparse", time_limit=15)), warn=True)


def test_auto_reset_gives_terminal_observation():
    fast = BatchedRoomsMazeEnv(num_envs=3, size=8, max_steps=5)
    ref = BatchedRoomsMazeEnv(num_envs=3, size=8, max_steps=5)  # the same env, driven the gymnasium way
    vec = VecCheckNan(SB3VecEnv(fast), raise_exception=True)
    vec.seed(4)
    obs = vec.reset()
    ref_obs, _ = ref.reset(seed=[4, 5, 6])
    np.testing.assert_array_equal(obs, ref_obs)
    for _ in range(12):
        actions = np.array([2, 1, 5])
        obs, rewards, dones, infos = vec.step(actions)
        r_obs, r_rew, r_term, r_trunc, _ = ref.step(actions)
        assert dones.tolist() == (r_term | r_trunc).tolist() and rewards.dtype == np.float32
        for i in np.flatnonzero(dones):
            np.testing.assert_array_equal(infos[i]["terminal_observation"], r_obs[i])
            assert infos[i]["TimeLimit.truncated"] == (r_trunc[i] and not r_term[i])
        if dones.any():
            # SB3 shows the new episode's first observation at once; gymnasium one step later.
            r_obs, *_ = ref.step(actions)
            np.testing.assert_array_equal(obs[dones], r_obs[dones])
            break
    else:
        pytest.fail("no episode ended")


def test_sequence_task_infos_per_env(sequence):
    vec = SB3VecEnv(MazeSequenceEnv(sequence, 2, "sparse", time_limit=3))
    vec.reset()
    for _ in range(3):
        obs, rewards, dones, infos = vec.step(np.array([0, 1]))
    assert dones.all() and all(i["TimeLimit.truncated"] for i in infos)
    assert infos[0]["mazes_solved"] == 0 and infos[0]["maze"] == 0
    np.testing.assert_array_equal(obs["grid"][0], sequence.start_obs[0])


class Flat(BaseFeaturesExtractor):
    """Every key flattened and concatenated (SB3's default CNN wants images of 36x36 or more)."""

    def __init__(self, space):
        size = sum(int(np.prod(s.shape)) for s in space.spaces.values())
        super().__init__(space, features_dim=size)

    def forward(self, obs):
        return th.cat([v.flatten(1).float() for v in obs.values()], dim=1)


def test_ppo_learns_a_few_steps_on_the_adapter(sequence):
    vec = VecMonitor(SB3VecEnv(MazeSequenceEnv(sequence, 4, "embedding", encoder, time_limit=20)))
    kwargs = {"features_extractor_class": Flat, "net_arch": [32]}
    model = PPO(
        "MultiInputPolicy", vec, n_steps=16, batch_size=32, n_epochs=1, seed=0, device="cpu", policy_kwargs=kwargs
    )
    model.learn(total_timesteps=128)
    assert model.num_timesteps >= 128


def test_adapter_rejects_other_autoreset_modes():
    with pytest.raises(ValueError, match="NEXT_STEP"):
        SB3VecEnv(BatchedRoomsMazeEnv(num_envs=1, autoreset_mode="SameStep"))
    with pytest.raises(ValueError, match="vector env of 1 env"):
        SingleEnv(gymnasium.make_vec("MiniGrid-RoomsMaze-8x8-v0", num_envs=2))
