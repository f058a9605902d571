"""Benchmarks: `python -m stages.bench <name> [--repeats N]` (world.py, encoder.py, ppo.py).

Each benchmark prints its figures and the median over repeats (this machine
is noisy). Long runs belong here, not in the test suite.

    demos   mazes per second of the demos stage (plan + minigrid replay), per grid size
    pairs   seconds to sample, label (oracle) and write 700k pairs of a 16×16 ×10 000 video
    env     steps/s: minigrid (sync, 64 envs) vs the batched env (64, 1024 envs), and the
            maze-sequence task with the embedding reward (64 envs) over a PPO run's 6 M steps
            from a fresh env (encoder calls included; a small conv encoder, then the TDC
            network), on 16×16 mazes
    encoder training pairs/s of the TDC, 8×8 and 16×16: plain fp32 eager loop vs the stage's
            runtime (bf16 autocast, channels-last, ...), same network, same run
    ppo     PPO env steps/s end to end (rollouts and updates), 16×16, 16 envs: SB3 on minigrid with
            the paper code's policy net vs the agent stage (sequence task, tdc reward, our net)
"""
