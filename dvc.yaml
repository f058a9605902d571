# The pipeline. One stage = one module under stages/ = one entry here.
# `dvc repro` runs what is out of date; `dvc metrics show` reads reports/.
# Every output persists: DVC does not delete it before the stage runs, so a stage that stops on a bad
# param or file keeps its last results (the stages replace their files atomically when they succeed).
stages:
  demos:
    foreach: ${datasets}
    do:
      cmd: python -m stages.demos ${key}
      deps:
        - stages/demos.py
        - stages/records.py
        - stages/world/maze.py
        - stages/world/minigrid_env.py
        - stages/world/render.py
        - stages/expert/bfs.py
        - stages/__init__.py
        - stages/atomic.py
        - stages/errors.py
        - stages/expert/__init__.py
        - stages/params.py
        - stages/paths.py
        - stages/world/__init__.py
      params:
        - datasets.${key}
        - demos
      outs:
        - data/demos/${key}:
            persist: true
        - reports/demos/${key}.json:
            cache: false
            persist: true

  pairs:
    foreach: ${datasets}
    do:
      cmd: python -m stages.pairs ${key}
      deps:
        - stages/pairs.py
        - stages/records.py
        - stages/expert/oracle.py
        - stages/expert/bfs.py
        - data/demos/${key}/frames.parquet
        - stages/__init__.py
        - stages/atomic.py
        - stages/errors.py
        - stages/expert/__init__.py
        - stages/params.py
        - stages/paths.py
        - stages/world/__init__.py
        - stages/world/maze.py
      params:
        - datasets.${key}
        - pairs
      outs:
        - data/pairs/${key}:
            persist: true
        - reports/pairs/${key}.json:
            cache: false
            persist: true

  tdc:
    foreach: ${datasets}
    do:
      # Idle OpenMP threads spin through a training step's many small ops instead of sleeping;
      # with other heavy work on the cores set PASSIVE (README, Speed).
      cmd: OMP_WAIT_POLICY=ACTIVE python -m stages.tdc ${key}
      deps:
        - stages/tdc.py
        - stages/paper.py
        - stages/encoders/augment.py
        - stages/encoders/networks.py
        - stages/encoders/kinds.py
        - stages/encoders/train.py
        - stages/runtime.py
        - stages/encoders/data.py
        - stages/encoders/files.py
        - stages/encoders/report.py
        - stages/plots.py
        - stages/records.py
        - data/demos/${key}/frames.parquet
        - data/pairs/${key}
        - reports/pairs/${key}.json
        - stages/__init__.py
        - stages/atomic.py
        - stages/encoders/__init__.py
        - stages/errors.py
        - stages/params.py
        - stages/paths.py
        - stages/world/__init__.py
        - stages/world/maze.py
      params:
        - datasets.${key}
        - pairs.buckets
        - tdc
        - tdc_by_dataset.${key}
      outs:
        - data/encoders/${key}/tdc.safetensors:
            persist: true
        - reports/encoders/${key}/tdc:
            cache: false
            persist: true

  vae:
    foreach: ${datasets}
    do:
      # Idle OpenMP threads spin through a training step's many small ops instead of sleeping;
      # with other heavy work on the cores set PASSIVE (README, Speed).
      cmd: OMP_WAIT_POLICY=ACTIVE python -m stages.vae ${key}
      deps:
        - stages/vae.py
        - stages/encoders/networks.py
        - stages/encoders/kinds.py
        - stages/encoders/train.py
        - stages/runtime.py
        - stages/encoders/data.py
        - stages/encoders/files.py
        - stages/encoders/report.py
        - stages/plots.py
        - stages/records.py
        - stages/world/render.py
        - data/demos/${key}/frames.parquet
        - data/pairs/${key}
        - stages/__init__.py
        - stages/atomic.py
        - stages/encoders/__init__.py
        - stages/errors.py
        - stages/params.py
        - stages/paths.py
        - stages/world/__init__.py
        - stages/world/maze.py
      params:
        - datasets.${key}
        - vae
      outs:
        - data/encoders/${key}/vae.safetensors:
            persist: true
        - reports/encoders/${key}/vae:
            cache: false
            persist: true

  analysis:
    foreach: ${datasets}
    do:
      cmd: python -m stages.analysis ${key}
      deps:
        - stages/analysis.py
        - stages/paper.py
        - stages/plots.py
        - stages/expert/oracle.py
        - stages/expert/bfs.py
        - stages/encoders/files.py
        - stages/encoders/networks.py
        - stages/encoders/kinds.py
        - stages/records.py
        - data/demos/${key}/frames.parquet
        - data/demos/${key}/mazes.parquet
        - data/pairs/${key}
        - data/encoders/${key}/tdc.safetensors
        - data/encoders/${key}/vae.safetensors
        - stages/__init__.py
        - stages/atomic.py
        - stages/encoders/__init__.py
        - stages/encoders/data.py
        - stages/encoders/train.py
        - stages/runtime.py
        - stages/errors.py
        - stages/expert/__init__.py
        - stages/params.py
        - stages/paths.py
        - stages/world/__init__.py
        - stages/world/maze.py
      params:
        - analysis
      outs:
        - reports/analysis/${key}:
            cache: false
            persist: true

  agent:
    # An embedding reward's run depends on its own encoder only: retraining the TDC reruns the
    # TDC agents, not the VAE ones or the sparse baselines (agent_sparse, below).
    matrix:
      dataset: ${agent.datasets}
      reward: [vae, tdc]
    cmd: python -m stages.agent ${item.dataset} ${item.reward}
    deps:
      - stages/agent/train.py
      - stages/agent/model_file.py
      - stages/agent/rollout.py
      - stages/agent/policy.py
      - stages/agent/vec_env.py
      - stages/paper.py
      - stages/plots.py
      - stages/agent/figure.py
      - stages/task
      - stages/world/batched.py
      - stages/world/maze.py
      - stages/encoders/files.py
      - stages/encoders/networks.py
      - stages/encoders/kinds.py
      - stages/records.py
      - data/demos/${item.dataset}/frames.parquet
      - data/demos/${item.dataset}/mazes.parquet
      - data/encoders/${item.dataset}/${item.reward}.safetensors
      - stages/__init__.py
      - stages/agent/__init__.py
      - stages/agent/__main__.py
      - stages/agent/resume.py
      - stages/atomic.py
      - stages/encoders/__init__.py
      - stages/encoders/data.py
      - stages/encoders/train.py
      - stages/runtime.py
      - stages/errors.py
      - stages/jit.py
      - stages/params.py
      - stages/paths.py
      - stages/world/__init__.py
      - stages/world/layout_kernel.py
    params:
      - datasets.${item.dataset}
      - checkpoint_every
      - task
      - agent
      - pairs.split
      - pairs.fractions
    outs:
      - data/agents/${item.dataset}/${item.reward}/model.zip:
          persist: true
      - reports/agents/${item.dataset}/${item.reward}:
          cache: false
          persist: true

  agent_sparse:
    # The pure-RL baseline: the same stage, paid at maze goals only, so no encoder is a dep.
    foreach: ${agent.datasets}
    do:
      cmd: python -m stages.agent ${item} sparse
      deps:
        - stages/agent/train.py
        - stages/agent/model_file.py
        - stages/agent/rollout.py
        - stages/agent/policy.py
        - stages/agent/vec_env.py
        - stages/paper.py
        - stages/plots.py
        - stages/agent/figure.py
        - stages/task
        - stages/world/batched.py
        - stages/world/maze.py
        - stages/encoders/files.py
        - stages/encoders/networks.py
        - stages/encoders/kinds.py
        - stages/records.py
        - data/demos/${item}/frames.parquet
        - data/demos/${item}/mazes.parquet
        - stages/__init__.py
        - stages/agent/__init__.py
        - stages/agent/__main__.py
        - stages/agent/resume.py
        - stages/atomic.py
        - stages/encoders/__init__.py
        - stages/encoders/data.py
        - stages/encoders/train.py
        - stages/runtime.py
        - stages/errors.py
        - stages/jit.py
        - stages/params.py
        - stages/paths.py
        - stages/world/__init__.py
        - stages/world/layout_kernel.py
      params:
        - datasets.${item}
        - checkpoint_every
        - task
        - agent
        - pairs.split
        - pairs.fractions
      outs:
        - data/agents/${item}/sparse/model.zip:
            persist: true
        - reports/agents/${item}/sparse:
            cache: false
            persist: true

  evaluate:
    # Like the agent stages: an embedding agent's rollouts depend on its own encoder only.
    matrix:
      dataset: ${agent.datasets}
      reward: [vae, tdc]
    cmd: python -m stages.evaluate ${item.dataset} ${item.reward}
    deps:
      - stages/evaluate.py
      - stages/paper.py
      - stages/agent/model_file.py
      - stages/agent/rollout.py
      - stages/agent/policy.py
      - stages/task
      - stages/world
      - stages/encoders/files.py
      - stages/encoders/networks.py
      - stages/encoders/kinds.py
      - stages/records.py
      - data/demos/${item.dataset}/frames.parquet
      - data/demos/${item.dataset}/mazes.parquet
      - data/encoders/${item.dataset}/${item.reward}.safetensors
      - data/agents/${item.dataset}/${item.reward}/model.zip
      - stages/__init__.py
      - stages/agent/__init__.py
      - stages/atomic.py
      - stages/encoders/__init__.py
      - stages/encoders/data.py
      - stages/encoders/train.py
      - stages/runtime.py
      - stages/errors.py
      - stages/jit.py
      - stages/params.py
      - stages/paths.py
    params:
      - datasets.${item.dataset}
      - checkpoint_every
      - task
      - pairs.split
      - pairs.fractions
      - evaluate
    outs:
      - data/eval/${item.dataset}/${item.reward}/rollouts.mcap:
          persist: true
      - reports/eval/${item.dataset}/${item.reward}:
          cache: false
          persist: true

  evaluate_sparse:
    foreach: ${agent.datasets}
    do:
      cmd: python -m stages.evaluate ${item} sparse
      deps:
        - stages/evaluate.py
        - stages/paper.py
        - stages/agent/model_file.py
        - stages/agent/rollout.py
        - stages/agent/policy.py
        - stages/task
        - stages/world
        - stages/encoders/files.py
        - stages/encoders/networks.py
        - stages/encoders/kinds.py
        - stages/records.py
        - data/demos/${item}/frames.parquet
        - data/demos/${item}/mazes.parquet
        - data/agents/${item}/sparse/model.zip
        - stages/__init__.py
        - stages/agent/__init__.py
        - stages/atomic.py
        - stages/encoders/__init__.py
        - stages/encoders/data.py
        - stages/encoders/train.py
        - stages/runtime.py
        - stages/errors.py
        - stages/jit.py
        - stages/params.py
        - stages/paths.py
      params:
        - datasets.${item}
        - checkpoint_every
        - task
        - pairs.split
        - pairs.fractions
        - evaluate
      outs:
        - data/eval/${item}/sparse/rollouts.mcap:
            persist: true
        - reports/eval/${item}/sparse:
            cache: false
            persist: true

  report:
    cmd: python -m stages.report
    deps:
      - stages/report.py
      - stages/runs.py
      - stages/agent/__init__.py
      - stages/agent/figure.py
      - stages/paper.py
      - stages/plots.py
      - reports/encoders
      - reports/pairs
      - reports/analysis
      - reports/agents
      - reports/eval
      - reports/experiments
      - stages/__init__.py
      - stages/atomic.py
      - stages/errors.py
      - stages/params.py
      - stages/paths.py
      - stages/world/__init__.py
      - stages/world/maze.py
      - stages/encoders/__init__.py
      - stages/encoders/files.py
      - stages/encoders/kinds.py
      - stages/encoders/networks.py
      - stages/runtime.py
    params:
      - datasets
      - checkpoint_every
      - task
      - agent.datasets
      - agent.total_timesteps
    outs:
      - reports/report.md:
          cache: false
          persist: true
      - reports/report:
          cache: false
          persist: true
    metrics:
      - reports/summary.json:
          cache: false

metrics:
  - reports/demos
  - reports/pairs
  - reports/encoders/maze8_1k/tdc/metrics.json
  - reports/encoders/maze8_1k/vae/metrics.json
  - reports/encoders/maze8_10k/tdc/metrics.json
  - reports/encoders/maze8_10k/vae/metrics.json
  - reports/encoders/maze16_1k/tdc/metrics.json
  - reports/encoders/maze16_1k/vae/metrics.json
  - reports/encoders/maze16_10k/tdc/metrics.json
  - reports/encoders/maze16_10k/vae/metrics.json
  - reports/analysis/maze8_1k/metrics.json
  - reports/analysis/maze8_10k/metrics.json
  - reports/analysis/maze16_1k/metrics.json
  - reports/analysis/maze16_10k/metrics.json
  - reports/agents/maze8_10k/sparse/metrics.json
  - reports/agents/maze8_10k/vae/metrics.json
  - reports/agents/maze8_10k/tdc/metrics.json
  - reports/agents/maze16_10k/sparse/metrics.json
  - reports/agents/maze16_10k/vae/metrics.json
  - reports/agents/maze16_10k/tdc/metrics.json
  - reports/eval/maze8_10k/sparse/metrics.json
  - reports/eval/maze8_10k/vae/metrics.json
  - reports/eval/maze8_10k/tdc/metrics.json
  - reports/eval/maze16_10k/sparse/metrics.json
  - reports/eval/maze16_10k/vae/metrics.json
  - reports/eval/maze16_10k/tdc/metrics.json

# Encoder and agent curves and pictures, listed per dataset (top-level entries take no foreach).
plots:
  - TDC accuracy:
      x: epoch
      y:
        reports/encoders/maze8_1k/tdc/curves.tsv: [train_acc, val_acc]
        reports/encoders/maze8_10k/tdc/curves.tsv: [train_acc, val_acc]
        reports/encoders/maze16_1k/tdc/curves.tsv: [train_acc, val_acc]
        reports/encoders/maze16_10k/tdc/curves.tsv: [train_acc, val_acc]
  - TDC loss:
      x: epoch
      y:
        reports/encoders/maze8_1k/tdc/curves.tsv: [train_loss, val_loss]
        reports/encoders/maze8_10k/tdc/curves.tsv: [train_loss, val_loss]
        reports/encoders/maze16_1k/tdc/curves.tsv: [train_loss, val_loss]
        reports/encoders/maze16_10k/tdc/curves.tsv: [train_loss, val_loss]
  - VAE loss (negative ELBO):
      x: epoch
      y:
        reports/encoders/maze8_1k/vae/curves.tsv: [train_loss, val_loss]
        reports/encoders/maze8_10k/vae/curves.tsv: [train_loss, val_loss]
        reports/encoders/maze16_1k/vae/curves.tsv: [train_loss, val_loss]
        reports/encoders/maze16_10k/vae/curves.tsv: [train_loss, val_loss]
  - Agent mean steps per solved maze (Figures 8-10):
      x: timesteps
      y:
        reports/agents/maze8_10k/sparse/curves.tsv: mean_steps_per_maze
        reports/agents/maze8_10k/vae/curves.tsv: mean_steps_per_maze
        reports/agents/maze8_10k/tdc/curves.tsv: mean_steps_per_maze
        reports/agents/maze16_10k/sparse/curves.tsv: mean_steps_per_maze
        reports/agents/maze16_10k/vae/curves.tsv: mean_steps_per_maze
        reports/agents/maze16_10k/tdc/curves.tsv: mean_steps_per_maze
  - Agent max checkpoint crossed (Figure 11):
      x: timesteps
      y:
        reports/agents/maze8_10k/sparse/curves.tsv: max_checkpoint
        reports/agents/maze8_10k/vae/curves.tsv: max_checkpoint
        reports/agents/maze8_10k/tdc/curves.tsv: max_checkpoint
        reports/agents/maze16_10k/sparse/curves.tsv: max_checkpoint
        reports/agents/maze16_10k/vae/curves.tsv: max_checkpoint
        reports/agents/maze16_10k/tdc/curves.tsv: max_checkpoint
  - Agent mazes solved per episode:
      x: timesteps
      y:
        reports/agents/maze8_10k/sparse/curves.tsv: mazes_solved
        reports/agents/maze8_10k/vae/curves.tsv: mazes_solved
        reports/agents/maze8_10k/tdc/curves.tsv: mazes_solved
        reports/agents/maze16_10k/sparse/curves.tsv: mazes_solved
        reports/agents/maze16_10k/vae/curves.tsv: mazes_solved
        reports/agents/maze16_10k/tdc/curves.tsv: mazes_solved
  - Analysis cosine distance against time difference (test mazes):
      x: dt
      y:
        reports/analysis/maze8_1k/distance_vs_time.tsv: [tdc_mean, vae_mean, raw_mean]
        reports/analysis/maze8_10k/distance_vs_time.tsv: [tdc_mean, vae_mean, raw_mean]
        reports/analysis/maze16_1k/distance_vs_time.tsv: [tdc_mean, vae_mean, raw_mean]
        reports/analysis/maze16_10k/distance_vs_time.tsv: [tdc_mean, vae_mean, raw_mean]
  - reports/encoders/maze8_1k/tdc/confusion.png
  - reports/encoders/maze8_1k/vae/reconstructions.png
  - reports/encoders/maze8_10k/tdc/confusion.png
  - reports/encoders/maze8_10k/vae/reconstructions.png
  - reports/encoders/maze16_1k/tdc/confusion.png
  - reports/encoders/maze16_1k/vae/reconstructions.png
  - reports/encoders/maze16_10k/tdc/confusion.png
  - reports/encoders/maze16_10k/vae/reconstructions.png
  - reports/analysis/maze8_1k/distance_vs_time.png
  - reports/analysis/maze8_1k/pca.png
  - reports/analysis/maze8_10k/distance_vs_time.png
  - reports/analysis/maze8_10k/pca.png
  - reports/analysis/maze16_1k/distance_vs_time.png
  - reports/analysis/maze16_1k/pca.png
  - reports/analysis/maze16_10k/distance_vs_time.png
  - reports/analysis/maze16_10k/pca.png
