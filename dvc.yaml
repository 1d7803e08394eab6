# The koop study. Systems and models come from params.yaml (`systems`, `models`), so a
# new system or model family needs no new stage block here. Each stage declares only
# the params keys it reads, so `dvc repro` reruns exactly what a change touches.
stages:
  simulate:
    foreach: ${systems}
    do:
      cmd: koop simulate --system ${item}
      deps:
        - koopcli/systems
        - koopcli/seeding.py
        - koopcli/stages/simulate.py
      params:
        - seed
        - simulate.${item}
      outs:
        - data/${item}/trajectories.zarr

  cluster-rbf:
    foreach: ${systems}
    do:
      cmd: koop cluster-rbf --system ${item}
      deps:
        - data/${item}/trajectories.zarr
        - koopcli/observables
        - koopcli/seeding.py
        - koopcli/stages/cluster_rbf.py
      params:
        - seed
        - cluster_rbf.${item}
      outs:
        - data/${item}/rbf.zarr

  train:
    matrix:
      system: ${systems}
      model: ${models}
    cmd: koop train --system ${item.system} --model ${item.model}
    deps:
      - data/${item.system}/trajectories.zarr
      - data/${item.system}/rbf.zarr
      - koopcli/models
      - koopcli/observables
      - koopcli/seeding.py
      - koopcli/stages/train.py
    params:
      - seed
      - train.device
      - train.${item.system}.stride
      - train.${item.system}.${item.model}
    outs:
      - data/${item.system}/models/${item.model}.zarr
    plots:
      - data/${item.system}/plots/${item.model}_train.csv:
          cache: false

  evaluate:
    matrix:
      system: ${systems}
      model: ${models}
    cmd: koop evaluate --system ${item.system} --model ${item.model}
    deps:
      - data/${item.system}/trajectories.zarr
      - data/${item.system}/models/${item.model}.zarr
      - koopcli/metrics.py
      - koopcli/models
      - koopcli/observables
      - koopcli/systems
      - koopcli/stages/evaluate.py
    params:
      - evaluate
    outs:
      - data/${item.system}/eval/${item.model}.zarr
    metrics:
      - data/${item.system}/metrics/${item.model}.json:
          cache: false
    plots:
      - data/${item.system}/plots/${item.model}.csv:
          cache: false
          x: step
          y: nrmse_mean

  report:
    cmd: koop report
    deps:
      - data
      - koopcli/report
      - koopcli/stages/report.py
    params:
      - report
      - systems
      - models
    outs:
      - reports/report.html:
          cache: false
      - reports/report.md:
          cache: false
