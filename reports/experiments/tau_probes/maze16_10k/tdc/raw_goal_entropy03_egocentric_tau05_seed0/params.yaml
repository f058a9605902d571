checkpoint_every: 4
datasets:
  maze8_1k:
    grid_size: 8
    mazes: 1000
    min_rooms: 1
    max_rooms: 2
    seed: 1
  maze8_10k:
    grid_size: 8
    mazes: 10000
    min_rooms: 1
    max_rooms: 2
    seed: 2
  maze16_1k:
    grid_size: 16
    mazes: 1000
    min_rooms: 3
    max_rooms: 6
    seed: 3
  maze16_10k:
    grid_size: 16
    mazes: 10000
    min_rooms: 3
    max_rooms: 6
    seed: 4
demos:
  random_prefix: 0
  image_mazes: 100
  image_tile_px: 8
pairs:
  sizes:
    train: 500000
    val: 100000
    test: 100000
  buckets:
  - - 0
  - - 1
  - - 2
  - - 3
    - 4
  - - 5
    - 10
  cross_maze: true
  split: maze
  fractions:
    train: 0.8
    val: 0.1
    test: 0.1
  shard_rows: 100000
  seed: 0
task:
  tau: 1.0e-06
  tau_fraction: 0.5
  embedding_norm: none
  window: 1
  start: first
  shaping: 0.0
  shaping_per_step: null
  observe_state: false
  observe_action: false
  goal_checkpoints: false
  goal_frame: false
  actions: all
  time_limit: 100
  goal_reward: 0.0
  embed_batch: 4096
tdc:
  epochs: 8
  epoch_size: 50000
  val_size: 20000
  batch_size: 128
  lr: 0.001
  schedule: onecycle
  warmup: 0.15
  patience: 10
  channels: 64
  embedding_dim: 256
  downsample: maxpool
  device: auto
  precision: auto
  threads: 0
  eval_batch_size: 2048
  augment: dihedral
  seed: 0
tdc_by_dataset:
  maze8_1k: {}
  maze8_10k:
    epochs: 12
  maze16_1k: {}
  maze16_10k:
    epochs: 32
    lr: 0.002
vae:
  epochs: 15
  epoch_size: 25000
  val_size: 20000
  batch_size: 128
  lr: 0.001
  schedule: constant
  warmup: 0.15
  kl_warmup_epochs: 3
  agent_weight: 50
  patience: 10
  channels: 64
  latent_dim: 32
  downsample: maxpool
  device: auto
  precision: auto
  threads: 0
  eval_batch_size: 2048
  seed: 0
analysis:
  mazes: 200
  triplets_per_maze: 100000
  pairs: 100000
  pca_mazes: 4
  seed: 0
agent:
  datasets:
  - maze8_10k
  - maze16_10k
  total_timesteps: 2000000
  n_envs: 16
  n_steps: 128
  n_epochs: 4
  n_minibatches: 4
  learning_rate: 0.00025
  clip_range: 0.1
  ent_coef: 0.01
  entropy_target: 0.3
  vf_coef: 0.5
  truncation: bootstrap
  max_grad_norm: 0.5
  gamma: 0.99
  gae_lambda: 0.95
  policy:
    net: patch
    channels: null
    hidden: null
    goal_input: concat
    goal_features: 64
    goal_norm: none
    view: egocentric
    net_arch:
    - 64
    action_floor: 0.0
    precision: auto
  save_every: 50
  heldout_every: 50
  heldout_mazes: 20
  device: cpu
  threads: 1
  seed: 0
evaluate:
  seeds: 3
  train_mazes: 200
  heldout_mazes: 50
  gif_mazes: 3
  image_tile_px: 8
  seed: 0
