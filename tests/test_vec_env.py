"""The SB3 adapter: SB3's env checks, its auto-reset semantics, and a PPO smoke run."""

import gymnasium
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.vec_env import VecCheckNan, VecMonitor

from stages.agent.train import make_ppo
from stages.agent.vec_env import SB3VecEnv, SingleEnv
from stages.params import AgentParams, PolicyParams, TaskParams
from stages.records import read_frames, read_mazes, select_mazes
from stages.task import MazeSequence, MazeSequenceEnv
from stages.world.batched import BatchedRoomsMazeEnv


@pytest.fixture(scope="module")
def sequence(demos_dirs):
    return MazeSequence.from_demos(demos_dirs[8][1], 8, 4)


def encoder(frames):
    z = frames.reshape(len(frames), -1).astype(np.float32)[:, :24]
    return z / (np.linalg.norm(z, axis=1, keepdims=True) + 1e-6)


def test_sb3_check_env_passes(sequence):
    check_env(SingleEnv(BatchedRoomsMazeEnv(num_envs=1, size=8, max_steps=20)), warn=True)
    check_env(SingleEnv(MazeSequenceEnv(sequence, 1, "embedding", encoder, TaskParams(time_limit=15))), warn=True)
    check_env(SingleEnv(MazeSequenceEnv(sequence, 1, "sparse", task=TaskParams(time_limit=15))), warn=True)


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
    vec = SB3VecEnv(MazeSequenceEnv(sequence, 2, "sparse", task=TaskParams(time_limit=3)))
    vec.reset()
    for _ in range(3):
        obs, rewards, dones, infos = vec.step(np.array([0, 1]))
    assert dones.all() and all(i["TimeLimit.truncated"] for i in infos)
    assert infos[0]["mazes_solved"] == 0 and infos[0]["maze"] == 0
    np.testing.assert_array_equal(obs["grid"][0], sequence.start_obs[0])


def test_ppo_on_the_adapter_beats_a_random_policy(demos_dirs):
    """The agent stage's PPO and policy net, through the adapter, on a toy task it must learn: the
    longest tiny maze alone, paid at every frame of its expert video (an exact embedding: the frame's
    codes), three idle steps allowed. 8 k steps lift the sampled policy's return well above chance."""
    demos = demos_dirs[8][1]
    frames, mazes = read_frames(demos / "frames.parquet"), read_mazes(demos / "mazes.parquet")
    longest = int(np.argmax(mazes.expert_length.to_numpy()))
    toy = MazeSequence.from_frames(*select_mazes(frames, mazes, [longest]), 8, 1, "the longest maze")
    exact = lambda obs: obs.reshape(len(obs), -1).astype(np.float32)  # noqa: E731
    env = VecMonitor(SB3VecEnv(MazeSequenceEnv(toy, 8, "embedding", exact, TaskParams(tau=0.5, time_limit=3))))
    policy = PolicyParams(channels=[8, 16], hidden=32, goal_features=16, net_arch=[32])
    model = make_ppo(env, AgentParams(n_envs=8, n_steps=64, n_minibatches=4, learning_rate=1e-3, policy=policy))

    def mean_return(act, episodes=64):
        env.seed(0)
        obs, returns = env.reset(), []
        while len(returns) < episodes:
            obs, _, _, infos = env.step(act(obs))
            returns += [info["episode"]["r"] for info in infos if "episode" in info]
        return float(np.mean(returns))

    rng = np.random.default_rng(0)
    chance = mean_return(lambda obs: rng.integers(0, 7, 8))
    threads = th.get_num_threads()
    th.set_num_threads(1)  # a net this small only waits for a second thread
    try:
        th.manual_seed(0)
        before = mean_return(lambda obs: model.predict(obs)[0])
        model.learn(8192)
        after = mean_return(lambda obs: model.predict(obs)[0])
    finally:
        th.set_num_threads(threads)
    assert max(chance, before) < 0.8 < 1.5 < after, (chance, before, after)


def test_adapter_rejects_other_autoreset_modes():
    with pytest.raises(ValueError, match="NEXT_STEP"):
        SB3VecEnv(BatchedRoomsMazeEnv(num_envs=1, autoreset_mode="SameStep"))
    with pytest.raises(ValueError, match="vector env of 1 env"):
        SingleEnv(gymnasium.make_vec("MiniGrid-RoomsMaze-8x8-v0", num_envs=2))
