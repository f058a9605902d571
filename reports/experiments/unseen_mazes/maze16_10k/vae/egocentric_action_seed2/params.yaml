agent:
  clip_range: 0.1
  datasets:
  - maze8_10k
  - maze16_10k
  device: cpu
  ent_coef: 0.01
  gae_lambda: 0.95
  gamma: 0.99
  heldout_every: 50
  heldout_mazes: 20
  learning_rate: 0.00025
  max_grad_norm: 0.5
  n_envs: 16
  n_epochs: 4
  n_minibatches: 4
  n_steps: 128
  policy:
    channels: null
    goal_features: 64
    goal_input: concat
    goal_norm: unit
    hidden: null
    net: patch
    net_arch:
    - 64
    precision: auto
    view: egocentric
  save_every: 50
  seed: 2
  threads: 1
  total_timesteps: 2000000
  truncation: bootstrap
  vf_coef: 0.5
analysis:
  mazes: 200
  pairs: 100000
  pca_mazes: 4
  seed: 0
  triplets_per_maze: 100000
checkpoint_every: 4
datasets:
  maze16_10k:
    grid_size: 16
    max_rooms: 6
    mazes: 10000
    min_rooms: 3
    seed: 4
  maze16_1k:
    grid_size: 16
    max_rooms: 6
    mazes: 1000
    min_rooms: 3
    seed: 3
  maze8_10k:
    grid_size: 8
    max_rooms: 2
    mazes: 10000
    min_rooms: 1
    seed: 2
  maze8_1k:
    grid_size: 8
    max_rooms: 2
    mazes: 1000
    min_rooms: 1
    seed: 1
demos:
  image_mazes: 100
  image_tile_px: 8
  random_prefix: 0
evaluate:
  gif_mazes: 3
  heldout_mazes: 50
  image_tile_px: 8
  seed: 0
  seeds: 3
  train_mazes: 200
pairs:
  buckets:
  - - 0
  - - 1
  - - 2
  - - 3
    - 4
  - - 5
    - 10
  cross_maze: true
  fractions:
    test: 0.1
    train: 0.8
    val: 0.1
  seed: 0
  shard_rows: 100000
  sizes:
    test: 100000
    train: 500000
    val: 100000
  split: maze
task:
  actions: all
  embed_batch: 4096
  embedding_norm: unit
  goal_checkpoints: false
  goal_frame: false
  goal_reward: 1.0
  observe_action: true
  observe_state: true
  shaping: 1.0
  start: random
  tau: 1.0e-06
  tau_fraction: 1.0
  time_limit: 100
  window: 3
tdc:
  augment: dihedral
  batch_size: 128
  channels: 64
  device: auto
  downsample: maxpool
  embedding_dim: 256
  epoch_size: 50000
  epochs: 8
  eval_batch_size: 2048
  lr: 0.001
  patience: 10
  precision: auto
  schedule: onecycle
  seed: 0
  threads: 0
  val_size: 20000
  warmup: 0.15
tdc_by_dataset:
  maze16_10k:
    epochs: 32
    lr: 0.002
  maze16_1k: {}
  maze8_10k:
    epochs: 12
  maze8_1k: {}
vae:
  agent_weight: 50
  batch_size: 128
  channels: 64
  device: auto
  downsample: maxpool
  epoch_size: 25000
  epochs: 15
  eval_batch_size: 2048
  kl_warmup_epochs: 3
  latent_dim: 32
  lr: 0.001
  patience: 10
  precision: auto
  schedule: constant
  seed: 0
  threads: 0
  val_size: 20000
  warmup: 0.15
