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
        - stages/world
        - stages/expert
      params:
        - datasets.${key}
        - demos
      outs:
        - data/demos/${key}
        - reports/demos/${key}.json:
            cache: false

metrics:
  - reports/demos
