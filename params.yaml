# Every random choice of the pipeline flows from here. Schema and allowed
# ranges: stages/params.py (one pydantic model per section).

# Frames of the expert video between two reward checkpoints (the paper: 4 and 8).
# `dvc exp run -S checkpoint_every=8` reruns what depends on it.
checkpoint_every: 4

# The paper's four demonstration datasets. Maze i of a dataset is
# gymnasium.make("MiniGrid-RoomsMaze-<N>x<N>-v0").reset(seed=seed*1000000 + i).
datasets:
  maze8_1k:   {grid_size: 8,  mazes: 1000,  min_rooms: 1, max_rooms: 2, seed: 1}
  maze8_10k:  {grid_size: 8,  mazes: 10000, min_rooms: 1, max_rooms: 2, seed: 2}
  maze16_1k:  {grid_size: 16, mazes: 1000,  min_rooms: 3, max_rooms: 6, seed: 3}
  maze16_10k: {grid_size: 16, mazes: 10000, min_rooms: 3, max_rooms: 6, seed: 4}

demos:
  random_prefix: 0    # random actions before the expert's plan (the paper's code used 10)
  image_mazes: 100    # mazes whose frames get a PNG render in demos.mcap
  image_tile_px: 8    # pixels per cell of those renders

pairs:
  sizes: {train: 500000, val: 100000, test: 100000}   # the paper's
  buckets: [[0], [1], [2], [3, 4], [5, 10]]           # time-difference classes: [d] or [lo, hi]
  cross_maze: true      # pairs may straddle consecutive mazes (the paper's flattened video)
  split: maze           # maze: train/val/test from disjoint mazes; video: all from one video (the paper)
  fractions: {train: 0.8, val: 0.1, test: 0.1}        # maze shares of the splits (split: maze)
  shard_rows: 100000    # rows per Parquet shard
  seed: 0

# The maze-sequence task (stages/task/sequence.py): the agent plays the video's
# mazes in order, paid at every checkpoint_every-th frame of the video.
task:
  tau: 1.0e-6         # checkpoint reached when ||phi(obs) - phi(checkpoint)|| < tau (the paper's)
  tau_fraction: null  # or tau = this x the encoder's median distance between consecutive frames
  embedding_norm: none # unit: compare mean-centred, L2-normalised embeddings (the paper's code); none: raw
  window: 1           # any of the next `window` checkpoints pays (1: in order, the paper's)
  start: first        # episodes begin at maze 0 (the paper's); random: at a train-split maze drawn per episode;
                      # frontier: at a maze drawn from 0 to the furthest the env has entered
  shaping: 0.0        # potential-based shaping gamma*Phi(s') - Phi(s), Phi = -||phi(s) - phi(goal)|| (0: off)
  shaping_per_step: null # or shaping = this / the encoder's median distance between consecutive frames
  observe_state: false # the policy also sees phi(s), its own state's embedding
  observe_action: false # the policy also sees its previous action (none on a maze's first step)
  goal_checkpoints: false # each maze's last frame (the agent on its goal) is a checkpoint too (the paper: no)
  goal_frame: false   # the policy also sees the next checkpoint's frame of the video (grid codes beside its own)
  actions: all        # the policy's actions: all (minigrid's 7); maze: left, right, forward, toggle (the paper's)
  time_limit: 100     # steps allowed from one checkpoint (sparse: goal) to the next
  goal_reward: 0.0    # embedding reward: extra reward per maze goal (the paper: none)
  embed_batch: 4096   # frames per encoder call

# The encoders (stages/tdc.py, stages/vae.py; networks: stages/encoders/networks.py).
# Defaults are the paper's (§4.2) except the budget and, for the TDC, the learning-rate
# schedule and augmentation: epochs × epoch_size is cut so that all 8 encoders of the four
# datasets train in about 30 min on a 2-core CPU (more of it to the datasets that gain most,
# tdc_by_dataset), and a one-cycle schedule gets further in that budget.
# The paper's budget (15 full epochs of the 500k training pairs):
#   dvc exp run -S tdc.epochs=15 -S tdc.epoch_size=0 -S tdc.val_size=0 \
#               -S tdc_by_dataset.maze8_10k.epochs=15 -S tdc_by_dataset.maze16_10k.epochs=15 \
#               -S vae.epochs=15 -S vae.epoch_size=0 -S vae.val_size=0
# and its exact recipe adds  -S tdc.schedule=constant -S tdc.lr=1.0e-4 -S tdc.augment=none \
#                            -S tdc_by_dataset.maze16_10k.lr=1.0e-4
tdc:
  epochs: 8             # the paper: 15
  epoch_size: 50000     # pairs per epoch; 0 = all train pairs (the paper: 500k)
  val_size: 20000       # val pairs scored per epoch; 0 = all (the paper: 100k). Test: always all.
  batch_size: 128       # the paper's
  lr: 1.0e-3            # Adam; with onecycle its peak (the paper: constant 1e-4)
  schedule: onecycle    # warm-up from lr/25, cosine decay to lr/1e4 (the paper: constant)
  warmup: 0.15          # share of the steps warming up
  patience: 10          # early stopping on val accuracy, the paper's
  channels: 64          # conv width of the trunk
  embedding_dim: 256    # the paper's
  downsample: maxpool   # or stride (the paper: both perform alike)
  device: auto          # CUDA when present
  precision: auto       # bf16 autocast on CPUs with bf16 units (avx512_bf16 / AMX) and on CUDA
  threads: 0            # torch CPU threads; 0 = one per core, but one for 8x8 grids (faster there)
  eval_batch_size: 2048
  augment: dihedral     # each train pair under one of the grid's 8 rotations/mirrors (the paper: none):
                        # labels survive it, and the few-maze datasets generalise better (README, Encoders)
  seed: 0
# Per dataset, the tdc keys its TDC sets otherwise: one entry per dataset ({} = none; stage
# tdc@<dataset> depends on its own entry only). 16x16 x10 000 is the slowest to learn, so it gets the
# largest share of the budget (README, Encoders).
tdc_by_dataset:
  maze8_1k: {}
  maze8_10k: {epochs: 12}
  maze16_1k: {}
  maze16_10k: {epochs: 32, lr: 2.0e-3}
vae:
  epochs: 15            # the paper's count (of smaller epochs); fewer leave the agent's cell undecoded
  epoch_size: 25000     # frames per epoch; 0 = all train frames
  val_size: 20000       # frames of the first 20k val pairs; 0 = all
  batch_size: 128
  lr: 1.0e-3            # the paper gives none for its VAE; at 1e-4 this budget leaves it far from converged
  schedule: constant
  warmup: 0.15          # (onecycle only)
  kl_warmup_epochs: 3   # KL weight 1/4, 2/4, 3/4, then 1: without it the latent ignores the agent
  agent_weight: 50      # the agent's cell counts 50x in the training reconstruction (1 = the plain ELBO):
                        # without it the latent ignores the one-cell agent (README, Encoders)
  patience: 10          # early stopping on the validation negative ELBO
  channels: 64
  latent_dim: 32        # the paper's
  downsample: maxpool
  device: auto
  precision: auto
  threads: 0
  eval_batch_size: 2048
  seed: 0

# The analysis (stages/analysis.py): is embedding distance a measure of temporal distance?
# The paper's Table 2 sampling: triplets per maze x mazes for k, pairs for rho.
analysis:
  mazes: 200
  triplets_per_maze: 100000
  pairs: 100000
  pca_mazes: 4          # test mazes in the PCA picture
  seed: 0

# The agent (stages/agent/): stable-baselines3 PPO on the maze sequence, one run per
# dataset x reward (sparse, vae, tdc). The paper's §4.2 gives GAE, lr 2.5e-4 decayed
# linearly, "gradient clipping at 0.1" and 16 processes; the rest is the Atari recipe of
# the PPO code it ran (ikostrikov/pytorch-a2c-ppo-acktr), whose clip parameter 0.1 is that
# "clipping". The budget is cut (the paper: 6 M steps a run); its budget (README, Agents):
#   dvc exp run -S agent.total_timesteps=6000000
agent:
  datasets: [maze8_10k, maze16_10k]
  total_timesteps: 2000000
  n_envs: 16            # the paper's 16 processes
  n_steps: 128          # steps per env per rollout (recipe)
  n_epochs: 4           # recipe
  n_minibatches: 4      # recipe: minibatches of 16 x 128 / 4 = 512
  learning_rate: 2.5e-4 # the paper's, decayed linearly to 0
  clip_range: 0.1       # the paper's "gradient clipping at 0.1": the recipe's PPO clip
  ent_coef: 0.01        # recipe
  entropy_target: 0.3   # nats: the bonus rises (x1.05 an update, to 1) while the entropy is below it, back to ent_coef
                        # above (null: the recipe's constant bonus)
  vf_coef: 0.5          # SB3's (the paper's PPO code: 1)
  truncation: bootstrap # a time-limit end bootstrapped from the value (the paper's code: terminal)
  max_grad_norm: 0.5    # recipe
  gamma: 0.99           # recipe
  gae_lambda: 0.95      # recipe (the paper: GAE)
  policy:               # stages/agent/policy.py
    net: patch          # one-hot grid -> 2x2 patches -> Linear, twice; conv: 3x3 convs at full resolution;
                        # paper: the paper code's three 3x3 stride-2 convs 64/128/256 and 512 hidden
    channels: null      # the net's widths; null = its own (patch, conv: [32, 64]; paper: [64, 128, 256])
    hidden: null        # the grid features; null = the net's own (patch, conv: 128; paper: 512)
    goal_input: concat  # the goal's features beside the grid's; gru: the goal sets a GRU cell's state (the paper)
                        # none: no goal input, the checkpoint reward alone (a control)
    goal_features: 64   # (concat) the goal's width
    goal_norm: none     # the goal raw, as the encoder gives it; unit: mean-centred and L2-normalised, as the
                        # paper's embedding network outputs it (README, Agents)
    view: grid          # the maze as it is (the paper); egocentric: turned and centred on the agent
    net_arch: [64]      # SB3's policy and value heads
    action_floor: 0.0   # ε: the policy is (1 − ε)·softmax + ε/A, every action kept at ε/A at least (0: SB3's)
    precision: auto     # the extractor in bf16 where the CPU has bf16 units
  save_every: 50        # rollouts between resumable checkpoints
  heldout_every: 50     # rollouts between plays of held-out mazes (curves.tsv heldout_solved); 0: never
  heldout_mazes: 20     # test-split mazes each play covers, one by one
  device: cpu           # a network this small runs faster on the CPU than through CUDA
  threads: 0            # torch threads of PPO's updates, 0 = one per core (rollouts run on one)
  seed: 0

# The evaluation (stages/evaluate.py): each agent rolled out, deterministic and sampled, on its
# training sequence, on held-out test-split mazes one by one, and on those mazes as one sequence.
evaluate:
  seeds: 3              # runs with sampled actions per condition, besides the deterministic one
  train_mazes: 200      # of the training sequence (an agent solving all of them stops there)
  heldout_mazes: 50     # test-split mazes (never seen by the encoders nor the agent)
  gif_mazes: 3          # agent.gif: this many training mazes, then as many held-out ones
  image_tile_px: 8
  seed: 0
