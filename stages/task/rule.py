"""The task's reward rule and step, as numba kernels over every env at once.

`reference.py` is the same task for one env written plainly, the specification; the parity test
(tests/test_task_reference.py) holds these kernels to it step for step.

One step of N envs is one kernel call, `step`: the mazes move (`world.batched.step_mazes`), then
`visit` finds the states to score and those the embedding cache lacks. Where it lacks none (nearly
every step once the start rooms are known) `finish` follows in the same call: `settle` applies the
rule per env (`begin_episode`, `goal_reached`, `matched`, the time limit), then the mazes it asks
for are loaded and the observation copied. Otherwise Python encodes the missing states in one batch
and calls `finish` itself. Kernels because numpy's many small calls per step would cost more than
the step; packed arrays because numba's dispatch costs per argument. Small helpers are inlined
(`inline="always"`): a call between kernels passes every array with a reference count update.
`jit.depends_on` recompiles a kernel when a kernel of another file it compiles in is edited.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from stages.jit import depends_on
from stages.task.cache import EMPTY, slot, state_key
from stages.world.batched import AGENT_DIR, AGENT_X, AGENT_Y, CELLS, OBS, OPEN_DOORS, STEP_COUNT, load_mazes, step_mazes

NO_TRUNCATION = 2**62  # the task's time limit replaces minigrid's max_steps

#: Columns of the envs' `episode`, int64[N, 9]: the maze (index in the sequence), the pointer (next
#: checkpoint to reach), the last checkpoint paid (−1 none), idle steps (since the last progress),
#: mazes solved and their steps, episodes begun (what `start_maze` draws from), checkpoints paid, and
#: the furthest maze the env has entered in any episode (what a frontier start draws up to).
MAZE, POINTER, LAST_PAID, IDLE, SOLVED, SOLVED_STEPS, EPISODES, PAID, FRONTIER = range(EPISODE_COLUMNS := 9)
#: `Rule.start`'s codes, `task.start`'s values in order.
STARTS = ("first", "random", "frontier")
FIRST, RANDOM, FRONTIER_START = range(len(STARTS))
#: Rows of `flags`, bool[3, N]: minigrid's terminated (the agent stepped onto its maze's goal) and
#: truncated (unused: the task has its own time limit), as `step_mazes` fills them; and the envs
#: whose episode ended last step (the next one restarts them).
GOAL, MINIGRID_TRUNCATED, RESTART = range(3)
#: A step's fresh outputs, packed: the rows of `scores` float64[2, N], `counts` int64[5, N] and
#: `endings` bool[3, N].
REWARD, MEAN_STEPS = range(2)
MAZES_SOLVED, MAX_CHECKPOINT, INFO_MAZE, INFO_CHECKPOINT, INFO_MAZE_STEPS, CHECKPOINTS_PAID = range(6)
OUT_TERMINATED, OUT_TRUNCATED, OUT_ENDED = range(3)
#: The column of the start table after `load_mazes`'s four: the start state's cache key.
START_KEY = 4


class Rule(NamedTuple):
    """The rule's scalars (`TaskParams` as the kernels read it). The kernels take it as a plain tuple,
    read by the field positions below: numba types a named tuple argument on every call, at a cost
    of ~2 µs a step (13 % of a 64-env step), a plain tuple in its fast path."""

    tau2: float  # τ²: a state pays a checkpoint when ‖φ(s) − φ(checkpoint)‖² < τ²
    window: int  # any of the next `window` checkpoints may pay (1: the paper's, in order)
    time_limit: int  # steps without progress that end an episode
    goal_pay: float  # reward per maze goal
    embedding: bool  # checkpoints pay (else the sparse task: goals only)
    start: int  # where an episode begins (`STARTS`): maze 0, a drawn maze, or a drawn maze up to the frontier
    seed: int  # of the start draws


TAU2, WINDOW, TIME_LIMIT, GOAL_PAY, EMBEDDING, START, SEED = range(len(Rule._fields))


@numba.njit(cache=True, inline="always")
def start_maze(seed, env, episode, num_mazes):
    """The maze env `env`'s `episode`-th episode begins at under a random start: a hash of the three
    (splitmix64's finaliser), uniform over the sequence's mazes, with no generator state to keep."""
    x = np.uint64(seed) * np.uint64(0x9E3779B97F4A7C15) + np.uint64(env) * np.uint64(0xD1B54A32D192ED03)
    x += np.uint64(episode)
    x ^= x >> np.uint64(30)
    x *= np.uint64(0xBF58476D1CE4E5B9)
    x ^= x >> np.uint64(27)
    x *= np.uint64(0x94D049BB133111EB)
    x ^= x >> np.uint64(31)
    return np.int64(x % np.uint64(num_mazes))


@numba.njit(cache=True, inline="always")
def begin_episode(episode, i, rule, first_checkpoint):
    """Env i's next episode: its maze (0; drawn from the sequence; or drawn from maze 0 to the furthest
    the env has entered), the pointer at that maze's first checkpoint, the counters zeroed. Returns the maze."""
    m = 0
    if rule[START] == RANDOM:
        m = start_maze(rule[SEED], i, episode[i, EPISODES], first_checkpoint.shape[0] - 1)
    elif rule[START] == FRONTIER_START:
        m = start_maze(rule[SEED], i, episode[i, EPISODES], episode[i, FRONTIER] + 1)
    episode[i, EPISODES] += 1
    episode[i, MAZE], episode[i, POINTER], episode[i, LAST_PAID] = m, first_checkpoint[m], -1
    episode[i, IDLE] = episode[i, SOLVED] = episode[i, SOLVED_STEPS] = episode[i, PAID] = 0
    return m


@depends_on(start_maze)
@numba.njit(cache=True)
def begin_episodes(episode, envs, rule, first_checkpoint):
    """`begin_episode` of each env in `envs` (a reset); their mazes."""
    mazes = np.empty(envs.shape[0], dtype=np.int64)
    for j in range(envs.shape[0]):
        mazes[j] = begin_episode(episode, envs[j], rule, first_checkpoint)
    return mazes


@numba.njit(cache=True, inline="always")
def goal_reached(episode, i, maze_steps, first_checkpoint):
    """Env i stepped onto its maze's goal after `maze_steps` steps: counted, and on to the next maze,
    whose checkpoints before its first are skipped unpaid. Returns that maze, or −1 after the last."""
    episode[i, SOLVED] += 1
    episode[i, SOLVED_STEPS] += maze_steps
    m = episode[i, MAZE] + 1
    if m == first_checkpoint.shape[0] - 1:
        return -1
    episode[i, MAZE] = m
    episode[i, POINTER] = max(episode[i, POINTER], first_checkpoint[m])
    episode[i, FRONTIER] = max(episode[i, FRONTIER], m)
    return m


@numba.njit(cache=True, inline="always")
def pays(embedding, checkpoint, tau2):
    """A state pays a checkpoint when ‖φ(s) − φ(checkpoint)‖² < τ² (float32[d] each; differences and
    squares in float32, summed in float64, in order). It stops summing once past τ²: with the
    paper's tiny τ, at the first entries."""
    d2 = 0.0
    for c in range(embedding.shape[0]):
        diff = embedding[c] - checkpoint[c]
        d2 += diff * diff
        if d2 >= tau2:
            return False
    return d2 < tau2


@numba.njit(cache=True, inline="always")
def matched(embedding, checkpoint_emb, pointer, window, tau2):
    """The first of the `window` checkpoints from `pointer` on that `embedding` pays, or −1
    (`checkpoint_emb`'s last row is the zero "goal" past the end, never paid)."""
    for p in range(pointer, min(pointer + window, checkpoint_emb.shape[0] - 1)):
        if pays(embedding, checkpoint_emb[p], tau2):
            return p
    return -1


@numba.njit(cache=True, inline="always")
def _add_miss(table, key, frame, miss_keys, miss_frames, misses):
    """Queue `key` (with its frame) for the encoder unless the cache or the queue has it; the new count."""
    if key == EMPTY or table[slot(table, key)] == key:
        return misses
    for j in range(misses):
        if miss_keys[j] == key:
            return misses
    miss_keys[misses] = key
    miss_frames[misses] = frame
    return misses + 1


@depends_on(slot, state_key)
@numba.njit(cache=True)
def visit(episode, flags, start, start_obs, grids, state, table, visits, miss_keys, miss_frames):
    """visits[i] = (key of the state env i stepped into, key of the next maze's start state if it
    reached its goal, EMPTY where none; the first one's slot in `table`, so that `settle` need not
    probe again); the distinct keys the table lacks go to miss_keys/miss_frames (room for 5 per env).
    Returns how many.

    A new state brings its three turned twins along (same cell and doors, the other directions; the
    key's last digit, the frame's agent cell): an agent turns often, and one encoder call of four
    frames costs far less than the four calls they would otherwise take.
    """
    obs = grids[OBS]
    size, num_mazes = obs.shape[1], start.shape[0]
    misses = 0
    for i in range(flags.shape[1]):
        visits[i, 0] = visits[i, 1] = EMPTY
        if flags[RESTART, i]:
            continue
        m = episode[i, MAZE]
        if flags[GOAL, i] and m + 1 < num_mazes:
            visits[i, 1] = start[m + 1, START_KEY]
            misses = _add_miss(table, visits[i, 1], start_obs[m + 1], miss_keys, miss_frames, misses)
        x, y, d = state[i, AGENT_X], state[i, AGENT_Y], state[i, AGENT_DIR]
        key = state_key(m, state[i, OPEN_DOORS], x, y, d, size)
        h = slot(table, key)
        visits[i, 0], visits[i, 2] = key, h
        if table[h] != key:  # a new state: queue it with its turned twins
            for turn in range(4):
                before = misses
                misses = _add_miss(table, key - d + (d + turn) % 4, obs[i], miss_keys, miss_frames, misses)
                if misses > before:
                    miss_frames[misses - 1, x, y, 2] = (d + turn) % 4
    return misses


@depends_on(slot, pays, start_maze)
@numba.njit(cache=True)
def settle(
    episode, flags, state, visits, table, rows, store, checkpoint_emb, first_checkpoint, rule,
    scores, counts, endings, loads, goal_obs, tabulated,
):  # fmt: skip
    """The rule for one step of every env: rewards, pointers, hand-overs, time limit, infos and
    episode-end figures, into the rows of scores, counts, endings; flags[RESTART, i] is set where env
    i's episode ends now (the next step restarts it). Returns (how many mazes to load: loads[0, :k]
    gets maze loads[1, :k]; how many of those are of mazes not `tabulated` yet; episodes ended)."""
    num_checkpoints = checkpoint_emb.shape[0] - 1
    k = ends = fresh = 0
    for i in range(flags.shape[1]):
        r, term, trunc, loaded = 0.0, False, False, False
        if flags[RESTART, i]:  # NEXT_STEP autoreset: a new episode begins; the action was ignored
            m = begin_episode(episode, i, rule, first_checkpoint)
            loads[0, k], loads[1, k], loaded = i, m, True
            fresh += not tabulated[m]
            k += 1
        else:
            progress = False
            # v = 0: the state the agent stepped into; v = 1: on a goal, the next maze's start state
            # (it follows the goal in the video).
            for v in range(2):
                if v == 1:
                    if not flags[GOAL, i]:
                        break
                    r += rule[GOAL_PAY]
                    progress = True
                    m = goal_reached(episode, i, state[i, STEP_COUNT], first_checkpoint)
                    if m < 0:
                        term = True
                        break
                    loads[0, k], loads[1, k], loaded = i, m, True
                    fresh += not tabulated[m]
                    k += 1
                key = visits[i, v]
                if not rule[EMBEDDING] or key == EMPTY or episode[i, POINTER] >= num_checkpoints:
                    continue
                h = visits[i, 2] if v == 0 else slot(table, key)
                if table[h] != key:  # a state that was new: encoded since, its slot changed (or the table grew)
                    h = slot(table, key)
                p = matched(store[rows[h]], checkpoint_emb, episode[i, POINTER], rule[WINDOW], rule[TAU2])
                if p >= 0:
                    episode[i, LAST_PAID], episode[i, POINTER] = p, p + 1
                    episode[i, PAID] += 1
                    r += 1.0
                    progress = True
            episode[i, IDLE] = 0 if progress else episode[i, IDLE] + 1
            trunc = not term and episode[i, IDLE] >= rule[TIME_LIMIT]
        done = term or trunc
        scores[REWARD, i] = r
        endings[OUT_TERMINATED, i], endings[OUT_TRUNCATED, i], endings[OUT_ENDED, i] = term, trunc, done
        flags[RESTART, i] = done
        ends += done
        if rule[EMBEDDING]:  # a plain loop: numba's row assignment checks for overlap, far slower
            p = episode[i, POINTER]
            for c in range(goal_obs.shape[1]):
                goal_obs[i, c] = checkpoint_emb[p, c]
        solved = episode[i, SOLVED]
        counts[MAZES_SOLVED, i] = solved if done else 0
        counts[MAX_CHECKPOINT, i] = episode[i, LAST_PAID] if done else -1
        counts[CHECKPOINTS_PAID, i] = episode[i, PAID] if done else 0
        scores[MEAN_STEPS, i] = episode[i, SOLVED_STEPS] / solved if done and solved > 0 else np.nan
        counts[INFO_MAZE, i], counts[INFO_CHECKPOINT, i] = episode[i, MAZE], episode[i, LAST_PAID]
        counts[INFO_MAZE_STEPS, i] = 0 if loaded else state[i, STEP_COUNT]  # a loaded maze starts at step 0
    return k, fresh, ends


@depends_on(settle, load_mazes)
@numba.njit(cache=True)
def finish(
    table, rows, store, scores, counts, endings, goal_obs, grid,
    grids, state, door_pos, episode, flags, visits, miss_keys, miss_frames, loads, tabulated, start, start_obs,
    maze_doors, first_checkpoint, checkpoint_emb, rule,
):  # fmt: skip
    """`settle`, the maze loads it asks for (after `visit` read the old mazes' frames), and the
    observation into `grid`; returns `settle`'s three numbers. The arguments are `step`'s."""
    k, fresh, ends = settle(
        episode, flags, state, visits, table, rows, store, checkpoint_emb, first_checkpoint, rule,
        scores, counts, endings, loads, goal_obs, tabulated,
    )  # fmt: skip
    if k:  # maze hand-overs and restarts
        load_mazes(grids[CELLS], grids[OBS], state, door_pos, loads[0, :k], loads[1, :k], start_obs, start, maze_doors)
    src, dst = grids[OBS].reshape(-1), grid.reshape(-1)  # a flat loop: numba's array assignment is slower
    for q in range(dst.shape[0]):
        dst[q] = src[q]
    return k, fresh, ends


@depends_on(step_mazes, visit, finish)
@numba.njit(cache=True)
def step(
    actions, table, rows, store, scores, counts, endings, goal_obs, grid,
    grids, state, door_pos, episode, flags, visits, miss_keys, miss_frames, loads, tabulated, start, start_obs,
    maze_doors, first_checkpoint, checkpoint_emb, rule,
):  # fmt: skip
    """One step of every env. The first nine arguments change from step to step (the cache's arrays
    when it grows); the rest are `MazeSequenceEnv._kernel_args`.

    Returns (the index of the first unknown action, or −1: then nothing moved; how many states
    `visit` queued for the encoder: then Python encodes them and calls `finish`; else `finish`'s
    three numbers).
    """
    # Envs restarting their episode stand still. `step_mazes` sets the ended flags in its `ended`
    # argument: a copy, so that flags[RESTART] stays the mask.
    ended = flags[RESTART].copy()
    # minigrid's reward goes to the reward row, which `settle` then fills with the task's.
    bad, _ = step_mazes(grids, state, door_pos, actions, ended, NO_TRUNCATION, scores[REWARD], flags[:2])
    if bad >= 0:
        return bad, 0, 0, 0, 0
    if rule[EMBEDDING]:
        misses = visit(episode, flags, start, start_obs, grids, state, table, visits, miss_keys, miss_frames)
        if misses:
            return -1, misses, 0, 0, 0
    k, fresh, ends = finish(
        table, rows, store, scores, counts, endings, goal_obs, grid,
        grids, state, door_pos, episode, flags, visits, miss_keys, miss_frames, loads, tabulated, start, start_obs,
        maze_doors, first_checkpoint, checkpoint_emb, rule,
    )  # fmt: skip
    return -1, 0, k, fresh, ends
