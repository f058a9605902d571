"""Stage `agent`: smoke runs of each reward, the logged episode figures, resume, determinism, bad input."""

import copy
import json
import tempfile
import zipfile

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from tiny import write_encoder

from stages.agent.model_file import load_model
from stages.agent.train import (
    ENT_COEF_CAP,
    ENTROPY_STEP,
    PhaseTimer,
    TrainingLog,
    adapted_ent_coef,
    make_env,
    make_ppo,
    run_agent,
)
from stages.encoders import EncoderFileError
from stages.params import AgentParams, ParamsError, PolicyParams, TaskParams, parse_params
from stages.records import read_mazes
from stages.runs import read_tsv
from stages.task import MazeSequence
from stages.task.rewards import REWARDS
from stages.world.maze import OBJ_AGENT

TINY = AgentParams(
    datasets=["tiny8"], total_timesteps=256, n_envs=2, n_steps=32, n_minibatches=2, n_epochs=2, save_every=1,
    policy=PolicyParams(channels=[4, 8], hidden=16, goal_features=8, net_arch=[16]),
)  # fmt: skip
TASK = TaskParams(time_limit=20)


@pytest.fixture(scope="module")
def world(demos_dirs, tmp_path_factory):
    """The shared tiny demos of both grid sizes and untrained tiny encoders for each (tdc and vae)."""
    root = tmp_path_factory.mktemp("agent")
    out = {}
    for size, (ds, demos) in demos_dirs.items():
        encoders = {
            kind: write_encoder(root / f"{kind}{size}.pt", kind, size, dim) for kind, dim in (("tdc", 8), ("vae", 4))
        }
        out[size] = (ds, demos, encoders)
    return out


def train(world, tmp_path, reward, size=8, params=TINY, every=4, **kw):
    ds, demos, encoders = world[size]
    out = tmp_path / reward
    model, report = out / "model.zip", out / "rep"
    return run_agent(f"tiny{size}", ds, reward, every, TASK, params, demos, encoders.get(reward), model, report, **kw)


@pytest.mark.parametrize("reward", REWARDS)
def test_each_reward_trains_and_writes_its_outputs(world, tmp_path, reward):
    m = train(world, tmp_path, reward)
    out = tmp_path / reward
    assert (out / "model.zip").stat().st_size > 0
    assert not (out / ".resume").exists() and not (out / ".agent.lock").exists()
    assert {p.name for p in (out / "rep").iterdir()} == {"metrics.json", "curves.tsv", "curves.png"}
    lines = (out / "rep/curves.tsv").read_text().splitlines()
    assert lines[0].split("\t")[0] == "timesteps" and len(lines) == 1 + 256 // 64
    assert [int(x.split("\t")[0]) for x in lines[1:]] == [64, 128, 192, 256]
    header = lines[0].split("\t")
    for line in lines[1:]:  # every rollout's update, the last one's too
        row = dict(zip(header, line.split("\t")))
        assert 0 < float(row["entropy"]) <= np.log(7) + 1e-3 and float(row["value_loss"]) >= 0
        assert 0 <= float(row["clip_fraction"]) <= 1 and row["approx_kl"] != "" and row["explained_variance"] != ""
    assert m["timesteps"] == 256 and m["reward"] == reward and m["episodes"] > 0
    assert set(m["final"]) == {"mean_steps_per_maze", "max_checkpoint", "mazes_solved", "episode_return"}
    assert m["timing"]["rollout_seconds"] > 0 and m["timing"]["update_seconds"] > 0


def test_a_run_leaves_no_logger_folder_in_the_temp_dir(world, tmp_path, monkeypatch):
    temp = tmp_path / "temp"
    temp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(temp))  # where SB3 would make its logger's folder
    train(world, tmp_path, "tdc")
    # (torch's one shared torchinductor_<user> cache may appear here: its first optimizer imports dynamo)
    assert list(temp.glob("SB3-*")) == []


def test_sparse_policy_sees_the_grid_only_and_embedding_policies_the_goal(world):
    ds, demos, encoders = world[8]
    sparse = make_env(ds, "sparse", 4, TASK, 2, demos, None)
    tdc = make_env(ds, "tdc", 4, TASK, 2, demos, encoders["tdc"])
    assert set(sparse.observation_space.spaces) == {"grid"}
    assert set(tdc.observation_space.spaces) == {"grid", "goal"} and tdc.observation_space["goal"].shape == (8,)
    assert make_ppo(tdc, TINY).policy.features_extractor.features_dim == 16 + 8


def grid_goal_space(size=8, d=8, goal_frame=False):
    from gymnasium import spaces

    grid = spaces.Box(0, 255, (3, size, size), np.uint8)
    observed = {"grid": grid, "goal": spaces.Box(-1, 1, (d,), np.float32)}
    return spaces.Dict({**observed, "goal_frame": grid} if goal_frame else observed)


def random_grid(b, size):
    return torch.stack([torch.randint(0, v, (b, size, size)) for v in (11, 6, 4)], dim=1).float()


def random_obs(b=4, size=8, d=8):
    return {"grid": random_grid(b, size), "goal": torch.randn(b, d), "goal_frame": random_grid(b, size)}


NET_VARIANTS = [
    dict(net="patch"), dict(net="conv"), dict(net="paper"), dict(net="patch", goal_input="gru"),
    dict(net="paper", goal_input="gru", goal_norm="unit"), dict(net="patch", goal_frame=True),
    dict(net="conv", goal_frame=True), dict(net="patch", view="egocentric"),
    dict(net="paper", view="egocentric", goal_frame=True), dict(net="patch", goal_input="none"),
]  # fmt: skip


@pytest.mark.parametrize("kw", NET_VARIANTS, ids=lambda kw: "-".join(str(v) for v in kw.values()))
def test_the_extractor_in_bf16_is_the_fp32_one_rounded(kw):
    from stages.agent.policy import GridGoalExtractor

    kw = dict(kw)
    space = grid_goal_space(goal_frame=kw.pop("goal_frame", False))
    torch.manual_seed(0)
    fp32 = GridGoalExtractor(space, **kw)
    bf16 = GridGoalExtractor(space, **kw, bf16=True)
    bf16.load_state_dict(fp32.state_dict())
    obs = random_obs()
    out = bf16(obs)
    hidden = 512 if kw["net"] == "paper" else 128
    goal = 64 if kw.get("goal_input", "concat") == "concat" else 0
    assert out.dtype == torch.float32 and out.shape == (4, hidden + goal)
    torch.testing.assert_close(out, fp32(obs), atol=0.05, rtol=0.05)


def test_with_no_goal_input_the_extractor_reads_the_grid_alone():
    from stages.agent.policy import GridGoalExtractor

    torch.manual_seed(0)
    extractor = GridGoalExtractor(grid_goal_space(), goal_input="none")
    assert extractor.features_dim == 128 and extractor.goal_net is None
    obs = random_obs()
    other = {**obs, "goal": torch.randn_like(obs["goal"])}
    assert torch.equal(extractor(obs), extractor(other))
    assert torch.equal(extractor(obs), extractor.fc(extractor.grid_features(obs)))


def test_with_no_goal_input_tdc_and_vae_agents_of_one_seed_are_the_same_run(world, tmp_path):
    """Both tiny encoders pay a checkpoint in its own state alone, so the reward does not tell them apart."""
    params = TINY.model_copy(update=dict(policy=TINY.policy.model_copy(update={"goal_input": "none"})))
    runs = {}
    for reward in ("tdc", "vae"):
        out = tmp_path / reward
        m = train(world, tmp_path, reward, params=params, every=1)
        assert m["best"]["max_checkpoint"] >= 1  # checkpoints were paid: the two rewards had something to differ in
        runs[reward] = (curves(out), load_model(out / "model.zip").policy.state_dict())
    (tdc_curves, tdc), (vae_curves, vae) = runs["tdc"], runs["vae"]
    assert tdc_curves == vae_curves and tdc.keys() == vae.keys()
    assert all(torch.equal(tdc[k], vae[k]) for k in tdc)


@pytest.mark.parametrize("goal_frame", [False, True])
def test_the_one_hot_sets_each_cells_three_code_planes_frame_by_frame(goal_frame):
    from stages.agent.policy import OFFSETS, GridGoalExtractor

    ours = GridGoalExtractor(grid_goal_space(8, goal_frame=goal_frame))
    frames = [random_grid(3, 8)] + ([random_grid(3, 8)] if goal_frame else [])
    codes = torch.cat(frames, dim=1).long().permute(0, 2, 3, 1)  # [B, W, W, 3·F]
    expected = torch.zeros(*codes.shape[:-1], 21 * len(frames))
    for f in range(len(frames)):
        for c, offset in enumerate(OFFSETS):
            expected.scatter_(-1, codes[..., 3 * f + c : 3 * f + c + 1] + 21 * f + offset, 1.0)
    assert torch.equal(ours.one_hot(codes), expected)


@pytest.mark.parametrize("size", [8, 16])
def test_the_paper_net_is_its_embedding_and_stride_2_convolutions(size):
    """The one-hot im2col net computes the paper code's net: per-channel embeddings to 8 (folded into the
    first layer's weights), three conv 3×3 stride 2 with zero padding, ReLU each."""
    from torch import nn

    from stages.agent.policy import OFFSETS, GridGoalExtractor
    from stages.encoders.networks import VOCAB

    torch.manual_seed(0)
    ours = GridGoalExtractor(grid_goal_space(size), net="paper", channels=(6, 5, 4), hidden=7)
    embed = [nn.Embedding(v, 8) for v in VOCAB]
    convs = [nn.Conv2d(24, 6, 3, 2, 1), nn.Conv2d(6, 5, 3, 2, 1), nn.Conv2d(5, 4, 3, 2, 1)]
    with torch.no_grad():
        # Layer 1 of ours reads [window cell (dy, dx), one-hot plane]; the reference's conv reads the
        # embeddings: its weights through the embedding tables are ours.
        w = convs[0].weight.permute(2, 3, 1, 0)  # [3, 3, 24, out]
        table = torch.zeros(24, 21)
        for c, e in enumerate(embed):
            table[8 * c : 8 * c + 8, OFFSETS[c] : OFFSETS[c] + VOCAB[c]] = e.weight.T
        ours.strided[0].weight.copy_(torch.einsum("yxeo,ep->oyxp", w, table).reshape(6, -1))
        ours.strided[0].bias.copy_(convs[0].bias)
        for layer, conv in zip(ours.strided[1:], convs[1:]):
            layer.weight.copy_(conv.weight.permute(0, 2, 3, 1).reshape(conv.out_channels, -1))
            layer.bias.copy_(conv.bias)
    obs = random_obs(3, size)
    codes = obs["grid"].long()
    x = torch.cat([e(codes[:, c]) for c, e in enumerate(embed)], dim=-1).permute(0, 3, 1, 2)
    for conv in convs:
        x = torch.relu(conv(x))
    torch.testing.assert_close(ours.grid_features(obs), x.permute(0, 2, 3, 1), atol=1e-5, rtol=1e-5)


def one_agent_grid(rng, size, x, y, d):
    """int64[size, size, 3] codes (x, y) of random cells with the agent at (x, y) facing d."""
    codes = np.stack([rng.integers(0, v, (size, size)) for v in (10, 6, 3)], axis=-1)
    codes[x, y] = (OBJ_AGENT, 0, d)
    return codes


def test_the_egocentric_view_puts_what_the_agent_faces_above_it_and_its_right_to_the_right():
    from stages.agent.policy import egocentric, egocentric_offsets

    codes = np.ones((8, 8, 3), np.int64)
    codes[3, 3] = (OBJ_AGENT, 0, 3)  # facing up: -y ahead, +x to its right
    codes[3, 2, 0], codes[4, 3, 0], codes[3, 4, 0] = 2, 8, 4  # a wall ahead, the goal right, a door behind
    view = egocentric(torch.from_numpy(codes)[None], egocentric_offsets(8))[0]
    c = 8 - 3
    assert view.shape == (12, 12, 3) and view[c, c].tolist() == [OBJ_AGENT, 0, 3]  # keeps its compass direction
    assert (view[c - 1, c, 0], view[c, c + 1, 0], view[c + 1, c, 0]) == (2, 8, 4)
    assert view[0, 0].tolist() == [0, 0, 0]  # off the grid: minigrid's "unseen"


@settings(max_examples=50, deadline=None)
@given(size=st.sampled_from([8, 16]), seed=st.integers(0, 2**31), d=st.integers(0, 3), data=st.data())
def test_the_egocentric_view_is_the_same_when_the_world_turns_with_the_agent(size, seed, d, data):
    """A quarter turn of the maze, the agent's direction turned with it, changes nothing the agent sees but
    its own compass direction; and every cell of the grid's inside stays in view wherever it stands."""
    from stages.agent.policy import egocentric, egocentric_offsets

    x, y = data.draw(st.integers(1, size - 2)), data.draw(st.integers(1, size - 2))
    codes = one_agent_grid(np.random.default_rng(seed), size, x, y, d)
    turned = codes.transpose(1, 0, 2)[::-1].copy()  # (x, y) -> (W-1-y, x): clockwise on screen
    turned[size - 1 - y, x, 2] = (d + 1) % 4
    offsets = egocentric_offsets(size)
    views = egocentric(torch.from_numpy(np.stack([codes, turned])), offsets)
    c = size - 3
    assert views[:, c, c].tolist() == [[OBJ_AGENT, 0, d], [OBJ_AGENT, 0, (d + 1) % 4]]
    views[:, c, c, 2] = 0
    assert torch.equal(views[0], views[1])
    named = codes.copy()  # each cell's number as its object code, to find it in the view
    named[..., 0] = 100 + np.arange(size * size).reshape(size, size)
    named[x, y, 0] = OBJ_AGENT
    seen = set(egocentric(torch.from_numpy(named)[None], offsets)[0, ..., 0].flatten().tolist())
    assert {100 + i * size + j for i in range(1, size - 1) for j in range(1, size - 1) if (i, j) != (x, y)} <= seen


def test_the_unit_goal_is_centred_and_normalised_and_the_gru_reads_it():
    from stages.agent.policy import GridGoalExtractor, unit_goal

    g = unit_goal(torch.randn(5, 8) * 3 + 1)
    torch.testing.assert_close(g.mean(dim=1), torch.zeros(5), atol=1e-6, rtol=0)
    torch.testing.assert_close(g.norm(dim=1), torch.ones(5))
    assert unit_goal(torch.zeros(2, 8)).abs().sum() == 0  # no checkpoint left: stays zero
    torch.manual_seed(0)
    gru = GridGoalExtractor(grid_goal_space(), goal_input="gru", goal_norm="unit")
    obs = random_obs()
    scaled = {"grid": obs["grid"], "goal": obs["goal"] * 5 + 2}  # the same goal once normalised
    torch.testing.assert_close(gru(obs), gru(scaled))
    other = {"grid": obs["grid"], "goal": obs["goal"].flip(0)}
    assert not torch.allclose(gru(obs), gru(other))  # the goal acts on the features


def truncation_buffer(world, truncation):
    """A PPO rollout of a policy that always plays `done` (nothing moves) for time_limit + 4 steps: the
    rewards SB3 stores (a bootstrapped time-limit end adds γ·V(last observation) to its reward) and dones."""
    ds, demos, encoders = world[8]
    env = make_env(ds, "tdc", 4, TASK, 1, demos, encoders["tdc"], truncation)
    params = TINY.model_copy(update=dict(n_envs=1, n_steps=TASK.time_limit + 4, n_minibatches=1))
    model = make_ppo(env, params)
    with torch.no_grad():  # always `done` (6), and a value of 1 everywhere
        model.policy.action_net.weight.zero_()
        model.policy.action_net.bias.copy_(torch.tensor([-1e9] * 6 + [0.0]))
        model.policy.value_net.weight.zero_()
        model.policy.value_net.bias.fill_(1.0)
    model._setup_learn(params.n_steps, callback=None)
    callback = PhaseTimer()
    callback.init_callback(model)
    model.collect_rollouts(model.env, callback, model.rollout_buffer, params.n_steps)  # env as PPO wraps it
    buf = model.rollout_buffer
    return buf.rewards[:, 0], buf.episode_starts[:, 0]


@pytest.mark.parametrize("truncation", ["bootstrap", "terminal"])
def test_a_time_limit_end_is_bootstrapped_or_terminal(world, truncation):
    rewards, starts = truncation_buffer(world, truncation)
    end = TASK.time_limit - 1  # the step whose action ends the episode: no progress in time_limit steps
    assert starts[end + 1] == 1 and starts[1 : end + 1].sum() == 0  # the next step starts an episode
    assert rewards[:end].tolist() == [0.0] * end  # nothing paid before
    expected = TINY.gamma * 1.0 if truncation == "bootstrap" else 0.0  # γ·V(last obs), V = 1
    assert rewards[end] == pytest.approx(expected)


@pytest.mark.parametrize(
    "policy",
    [dict(net="paper", channels=[4, 4, 8], hidden=16), dict(goal_input="gru", goal_norm="unit"),
     dict(view="egocentric"), dict(action_floor=0.2), dict(goal_input="none")],
    ids=["paper-net", "gru-unit-goal", "egocentric", "action-floor", "no-goal"],
)  # fmt: skip
def test_each_policy_option_trains_through_the_stage_reproducibly(world, tmp_path, policy):
    params = TINY.model_copy(
        update=dict(total_timesteps=128, truncation="terminal", vf_coef=1.0,
                    policy=TINY.policy.model_copy(update=policy))
    )  # fmt: skip
    runs = []
    for k in range(2):
        m = train(world, tmp_path / str(k), "tdc", params=params)
        runs.append((curves(tmp_path / str(k) / "tdc"), (tmp_path / str(k) / "tdc/model.zip").read_bytes()))
    assert m["timesteps"] == 128 and runs[0] == runs[1]
    loaded = load_model(tmp_path / "0/tdc/model.zip")
    extractor = loaded.policy.features_extractor
    assert (extractor.net, extractor.goal_input) == (policy.get("net", "patch"), policy.get("goal_input", "concat"))
    assert (extractor.view is not None) == ("view" in policy)  # the model file records a view not the grid's
    assert loaded.vf_coef == 1.0 and loaded.policy.action_floor == policy.get("action_floor", 0.0)


@settings(max_examples=20, deadline=None)
@given(floor=st.floats(0.0, 0.99), seed=st.integers(0, 2**16))
def test_the_action_floor_mixes_the_softmax_with_uniform_and_keeps_its_argmax(world, floor, seed):
    ds, demos, encoders = world[8]
    env = make_env(ds, "tdc", 4, TASK, 4, demos, encoders["tdc"])
    plain = make_ppo(env, TINY).policy
    floored = make_ppo(env, TINY.model_copy(update=dict(policy=TINY.policy.model_copy(update={"action_floor": floor}))))
    floored.policy.load_state_dict(plain.state_dict())
    torch.manual_seed(seed)
    latent = torch.randn(4, TINY.policy.net_arch[-1]) * 10
    p = plain._get_action_dist_from_latent(latent).distribution.probs
    q = floored.policy._get_action_dist_from_latent(latent).distribution.probs
    n = p.shape[-1]
    assert torch.allclose(q, (1 - floor) * p + floor / n) and torch.all(q >= floor / n - 1e-7)
    assert torch.allclose(q.sum(-1), torch.ones(4)) and torch.equal(q.argmax(-1), p.argmax(-1))
    if floor == 0.0:
        assert torch.equal(q, p)  # off: SB3's own distribution


def logged_row(env, actions):
    """Play `actions` (one row per step) through the stage's TrainingLog; the row it logs for that rollout."""
    log = TrainingLog([], 10**6, 10**9, lambda: None, progress=False)
    log.init_callback(make_ppo(env, TINY.model_copy(update=dict(n_envs=env.num_envs))))
    log.on_training_start({}, {})
    log.on_rollout_start()
    env.reset()
    for a in actions:
        _, rewards, dones, infos = env.step(np.asarray(a))
        log.update_locals({"rewards": rewards, "dones": dones, "infos": infos})
        log.on_step()
    log.on_rollout_end()
    return log.rows[-1]


@pytest.mark.parametrize("size", [8, 16])
def test_logged_figures_of_the_experts_own_actions(world, size):
    ds, demos, encoders = world[size]
    env = make_env(ds, "tdc", 4, TASK, 1, demos, encoders["tdc"])
    seq = MazeSequence.from_demos(demos, size, 4)
    row = logged_row(env, [[a] for a in seq.expert_actions])
    mazes = read_mazes(demos / "mazes.parquet")
    assert row["episodes"] == 1 and row["mazes_solved"] == len(mazes)
    assert row["max_checkpoint"] == seq.num_checkpoints - 1  # every checkpoint collected
    assert row["mean_steps_per_maze"] == pytest.approx(mazes.expert_length.mean(), abs=5e-4)  # expert lengths
    assert row["episode_return"] == seq.num_checkpoints


def test_logged_figures_of_a_do_nothing_policy(world):
    ds, demos, encoders = world[8]
    env = make_env(ds, "vae", 4, TASK, 3, demos, encoders["vae"])
    done_action = 6  # minigrid's `done`: nothing moves
    row = logged_row(env, [[done_action] * 3] * TASK.time_limit)
    # Truncated after time_limit steps, each env: three episodes, no checkpoint, no maze.
    assert row["episodes"] == 3 and row["max_checkpoint"] == -1 and row["mazes_solved"] == 0
    assert row["mean_steps_per_maze"] is None and row["episode_return"] == 0
    assert logged_row(env, [[done_action] * 3] * (TASK.time_limit - 1))["episodes"] == 0


def interrupt_at_third_rollout(monkeypatch):
    """Make the next run stop (KeyboardInterrupt) as its third rollout ends: its checkpoint holds two."""
    original = TrainingLog._on_rollout_end

    def crash_at_third(self):
        original(self)
        if len(self.rows) == 3:
            raise KeyboardInterrupt

    monkeypatch.setattr(TrainingLog, "_on_rollout_end", crash_at_third)


def curves(out, timing=False):
    """curves.tsv's rows, without the timing column unless asked."""
    rows = [line.split("\t") for line in (out / "rep/curves.tsv").read_text().splitlines()]
    return rows if timing else [r[:-1] for r in rows]


@settings(max_examples=50, deadline=None)
@given(coef=st.floats(0.0, 1.0), entropy=st.floats(0.0, 3.0), target=st.floats(0.0, 3.0), floor=st.floats(0.0, 0.5))
def test_the_entropy_bonus_rises_below_the_target_and_falls_back_to_its_floor(coef, entropy, target, floor):
    coef = max(coef, floor)  # where the controller keeps it
    new = adapted_ent_coef(coef, entropy, target, floor)
    assert floor <= new <= ENT_COEF_CAP
    if entropy < target:  # up one step, unless at the ceiling
        assert new == pytest.approx(min(coef * ENTROPY_STEP, ENT_COEF_CAP))
    else:  # down one step, unless at the floor
        assert new == pytest.approx(max(coef / ENTROPY_STEP, floor))


def test_an_entropy_target_raises_the_bonus_each_update_the_entropy_is_below_it(world, tmp_path):
    # 5 nats is above any policy's entropy over 7 actions (ln 7 < 2): every update raises the bonus.
    params = TINY.model_copy(update=dict(total_timesteps=128, entropy_target=5.0))
    train(world, tmp_path, "tdc", params=params)
    bonus = lambda out: [float(r["ent_coef"]) for r in read_tsv(out / "rep/curves.tsv")]  # noqa: E731
    assert bonus(tmp_path / "tdc") == [float(f"{TINY.ent_coef * ENTROPY_STEP**k:.4g}") for k in range(2)]
    assert load_model(tmp_path / "tdc/model.zip").ent_coef == TINY.ent_coef * ENTROPY_STEP  # the last update's
    train(world, tmp_path / "off", "tdc", params=params.model_copy(update=dict(entropy_target=None)))
    assert bonus(tmp_path / "off/tdc") == [TINY.ent_coef] * 2  # the recipe: constant


@pytest.mark.parametrize("entropy_target", [None, 5.0], ids=["constant-bonus", "entropy-target"])
def test_an_interrupted_run_resumes_to_the_uninterrupted_runs_model(world, tmp_path, monkeypatch, entropy_target):
    params = TINY.model_copy(update=dict(entropy_target=entropy_target))
    interrupt_at_third_rollout(monkeypatch)
    with pytest.raises(KeyboardInterrupt):
        train(world, tmp_path / "a", "tdc", params=params)
    out = tmp_path / "a/tdc"
    assert (out / ".resume/model.zip").exists() and not (out / "model.zip").exists()
    saved = json.loads((out / ".resume/state.json").read_text())["rows"]
    monkeypatch.undo()
    m = train(world, tmp_path / "a", "tdc", params=params)
    assert m["timesteps"] == 256
    rows = curves(out, timing=True)[1:]
    assert [int(r[0]) for r in rows] == [64, 128, 192, 256]  # two rollouts from the resume folder, two resumed
    # The first two rows are the resume folder's, timing included (a fresh start would time them anew).
    assert [float(r[-1]) for r in rows[:2]] == [r["steps_per_second"] for r in saved]
    assert not (out / ".resume").exists()
    train(world, tmp_path / "b", "tdc", params=params)  # uninterrupted
    assert curves(out) == curves(tmp_path / "b/tdc")
    assert (out / "model.zip").read_bytes() == (tmp_path / "b/tdc/model.zip").read_bytes()


def test_a_checkpoint_of_other_params_is_not_resumed(world, tmp_path, monkeypatch):
    interrupt_at_third_rollout(monkeypatch)
    with pytest.raises(KeyboardInterrupt):
        train(world, tmp_path / "a", "sparse")
    monkeypatch.undo()
    other = TINY.model_copy(update=dict(seed=1))
    train(world, tmp_path / "a", "sparse", params=other)  # the checkpoint is seed 0's: start afresh
    train(world, tmp_path / "b", "sparse", params=other)
    assert curves(tmp_path / "a/sparse") == curves(tmp_path / "b/sparse")


def test_same_params_give_the_same_curves_and_model(world, tmp_path):
    runs = []
    for k in range(2):
        train(world, tmp_path / str(k), "tdc", params=TINY.model_copy(update=dict(total_timesteps=128)))
        out = tmp_path / str(k) / "tdc"
        runs.append((curves(out), (out / "model.zip").read_bytes()))
    assert runs[0][0] == runs[1][0]  # every column but steps_per_second
    assert runs[0][1] == runs[1][1]
    # No pickle in the file (nor the memory addresses of its reprs, which differ between processes).
    with zipfile.ZipFile(tmp_path / "0/tdc/model.zip") as z:
        assert b":serialized:" not in z.read("data") and b" at 0x" not in z.read("data")
    assert load_model(tmp_path / "0/tdc/model.zip").num_timesteps == 128


def test_bad_agent_params_fail_at_load_naming_the_key():
    good = {
        "datasets": {"maze8": {"grid_size": 8, "mazes": 10, "min_rooms": 1, "max_rooms": 2, "seed": 1}},
        "agent": {"datasets": ["maze8"]},
    }
    assert parse_params(good).agent.batch_size == 512
    for change, message in [
        ({"n_minibatches": 3}, r"agent\.n_minibatches = 3: must divide n_envs × n_steps = 2048"),
        ({"clip_range": -0.1}, r"agent\.clip_range = -0\.1: must be greater than or equal to 0"),
        ({"datasets": ["maze16"]}, r"agent\.datasets: \['maze16'\] not in datasets"),
        ({"policy": {"net": "mlp"}}, r"agent\.policy\.net = 'mlp': must be 'patch', 'conv' or 'paper'"),
        ({"policy": {"net": "paper", "channels": [8, 8]}}, r"agent\.policy\.channels = \[8, 8\]: net paper takes 3"),
        ({"policy": {"goal_input": "film"}}, r"agent\.policy\.goal_input = 'film': must be 'concat', 'gru' or 'none'"),
        ({"truncation": "cut"}, r"agent\.truncation = 'cut': must be 'bootstrap' or 'terminal'"),
        ({"lr": 1e-3}, r"agent: unknown key\(s\) \['lr'\]"),
    ]:
        raw = copy.deepcopy(good)
        raw["agent"].update(change)
        with pytest.raises(ParamsError, match=message):
            parse_params(raw)
    state_without_goal = {
        **good,
        "task": {"observe_state": True},
        "agent": {**good["agent"], "policy": {"goal_input": "none"}},
    }
    with pytest.raises(ParamsError, match=r"task\.observe_state = true and agent\.policy\.goal_input = 'none'"):
        parse_params(state_without_goal)


def test_a_missing_or_wrong_encoder_fails_before_any_training(world, tmp_path):
    ds, demos, encoders = world[8]
    out = tmp_path / "out"
    run = lambda reward, path: run_agent(  # noqa: E731
        "tiny8", ds, reward, 4, TASK, TINY, demos, path, out / "model.zip", out / "reports"
    )
    with pytest.raises(EncoderFileError, match="nowhere.pt: no encoder file"):
        run("tdc", tmp_path / "nowhere.pt")
    with pytest.raises(EncoderFileError, match=r"tdc16.pt: encoder for 16x16 grids, the dataset's mazes are 8x8"):
        run("tdc", world[16][2]["tdc"])
    with pytest.raises(EncoderFileError, match=r"vae8.pt: a vae encoder, expected the tdc encoder"):
        run("tdc", encoders["vae"])
    with pytest.raises(ParamsError, match=r"reward = 'rl': must be one of"):
        run("rl", None)
    assert not out.exists()


def test_a_broken_resume_file_is_discarded_and_the_run_starts_afresh(world, tmp_path, monkeypatch, capsys):
    interrupt_at_third_rollout(monkeypatch)
    with pytest.raises(KeyboardInterrupt):
        train(world, tmp_path / "a", "tdc")
    monkeypatch.undo()
    resume = tmp_path / "a/tdc/.resume"
    (resume / "model.zip").write_bytes((resume / "model.zip").read_bytes()[:100])  # truncated
    train(world, tmp_path / "a", "tdc")
    assert "discarding the broken resume folder" in capsys.readouterr().out
    train(world, tmp_path / "b", "tdc")
    assert curves(tmp_path / "a/tdc") == curves(tmp_path / "b/tdc")  # the same as a run from scratch
    assert not resume.exists()


def test_a_run_refuses_while_another_live_process_writes_its_outputs(world, tmp_path):
    import subprocess
    import sys

    from stages.errors import BusyError

    lock = tmp_path / "tdc/.agent.lock"
    lock.parent.mkdir(parents=True)
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        lock.write_text(str(other.pid))
        with pytest.raises(BusyError, match=rf"\.agent\.lock: process {other.pid} is writing these outputs"):
            train(world, tmp_path, "tdc")
        assert not (tmp_path / "tdc/model.zip").exists()
    finally:
        other.kill()
        other.wait()
    train(world, tmp_path, "tdc")  # its process gone, the lock is stale: taken over, and released after
    assert (tmp_path / "tdc/model.zip").exists() and not lock.exists()


KILLED_RUN = """
import json, sys
from pathlib import Path
from stages.agent.train import run_agent
from stages.params import AgentParams, DatasetParams, TaskParams
a = json.loads(sys.argv[1])
run_agent("tiny8", DatasetParams(**a["ds"]), "tdc", 4, TaskParams(**a["task"]), AgentParams(**a["agent"]),
          Path(a["demos"]), Path(a["encoder"]), Path(a["out"]) / "model.zip", Path(a["out"]) / "rep")
"""


def test_a_run_killed_by_sigkill_resumes_to_the_same_model_bytes(world, tmp_path):
    """And while the killed run lived, a second one refused to write beside it."""
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    from stages.errors import BusyError

    ds, demos, encoders = world[8]
    params = TINY.model_copy(update=dict(total_timesteps=64 * 100))
    out = tmp_path / "killed" / "tdc"
    args = dict(ds=ds.model_dump(), task=TASK.model_dump(), agent=params.model_dump(), demos=str(demos),
                encoder=str(encoders["tdc"]), out=str(out))  # fmt: skip
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(root)}
    child = subprocess.Popen([sys.executable, "-c", KILLED_RUN, json.dumps(args)], cwd=root, env=env)
    deadline = time.monotonic() + 120
    while not (out / ".resume/state.json").exists() and child.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert child.poll() is None, "the run ended before a second one could try"
    # While it lives (an orphan of a killed dvc, say), a second run refuses.
    with pytest.raises(BusyError, match=rf"\.agent\.lock: process {child.pid} is writing these outputs"):
        train(world, tmp_path / "killed", "tdc", params=params)
    child.send_signal(signal.SIGKILL)
    child.wait()
    assert not (out / "model.zip").exists(), "the run ended before it could be killed"
    assert (out / ".agent.lock").exists()  # left by the killed process: stale
    saved = json.loads((out / ".resume/state.json").read_text())["rows"]
    train(world, tmp_path / "killed", "tdc", params=params)  # resumes from the resume folder
    timing = [float(r[-1]) for r in curves(out, timing=True)[1 : len(saved) + 1]]
    assert saved and timing == [r["steps_per_second"] for r in saved]  # those rows came from the folder
    train(world, tmp_path / "whole", "tdc", params=params)
    assert (out / "model.zip").read_bytes() == (tmp_path / "whole/tdc/model.zip").read_bytes()
    assert curves(out) == curves(tmp_path / "whole/tdc")


def test_a_mazes_file_without_first_frame_stops_agent_and_evaluate_naming_it(world, tmp_path):
    import shutil

    import pyarrow.parquet as pq

    from stages.errors import BadFileError
    from stages.evaluate import run_evaluate
    from stages.params import EvaluateParams, PairsParams

    ds, demos, encoders = world[8]
    broken = tmp_path / "demos"
    shutil.copytree(demos, broken)
    pq.write_table(pq.read_table(demos / "mazes.parquet").drop_columns(["first_frame"]), broken / "mazes.parquet")
    said = r"demos/mazes\.parquet: not a mazes file; it lacks the columns \['first_frame'\]"
    with pytest.raises(BadFileError, match=said):
        run_agent("tiny8", ds, "tdc", 4, TASK, TINY, broken, encoders["tdc"], tmp_path / "m.zip", tmp_path / "r")
    model = tmp_path / "good"
    train(world, model, "tdc")
    with pytest.raises(BadFileError, match=said):
        run_evaluate("tiny8", ds, "tdc", 4, TASK, PairsParams(), EvaluateParams(seeds=0, gif_mazes=0), broken,
                     encoders["tdc"], model / "tdc/model.zip", tmp_path / "r.mcap", tmp_path / "e")  # fmt: skip
