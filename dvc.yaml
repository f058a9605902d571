# The pipeline. One stage = one module under stages/ = one entry here.
# `dvc repro` runs what is out of date; `dvc metrics show` reads reports/.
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
      params:
        - datasets.${key}
        - demos
      outs:
        - data/demos/${key}
        - reports/demos/${key}.json:
            cache: false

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
      params:
        - datasets.${key}
        - pairs
      outs:
        - data/pairs/${key}
        - reports/pairs/${key}.json:
            cache: false

metrics:
  - reports/demos
  - reports/pairs
