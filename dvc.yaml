# The koop study. Entries come from `systems` (entry -> system module) and models from
# `models` (no RBF set) and `rbf_models` (each with its own RBF set) in params.yaml, so a
# new system, variant or model needs no new stage block here. Each stage depends on one
# digest of the code it runs (data/code/<family>.json, written by the `code` stage from the
# modules the stage imports and the registry entries it looks up, measured from the source:
# koopcli/stages/code_digest.py) and one file of the params.yaml keys it reads
# (data/params/<stage>.json, written by the `params` stage from each stage module's own
# PARAMS_KEYS: koopcli/stages/params_digest.py), so `dvc repro` reruns exactly what a change
# touches; `koop status` says which stages that is, and why, before anything runs.
stages:
  code:                      # sha256 of the files each stage family runs; a code change
    cmd: koop digest-code    # reruns this, then the stages whose family file changed
    deps:
      - koopcli
    params:
      - systems              # one family per study entry (its system's code)
      - control              # and per control block (its entry's system)
    outs:
      - data/code

  params:                    # the params.yaml keys each stage reads; a params change reruns
    cmd: koop digest-params  # this, then the stages whose file changed
    deps:
      - data/code/params.json
    params:
      - params.yaml:
    outs:
      - data/params

  simulate:
    foreach: ${systems}
    do:
      cmd: koop simulate --system ${key}
      deps:
        - data/code/simulate-${key}.json
        - data/params/simulate-${key}.json
      outs:
        - data/${key}/trajectories.zarr

  cluster-rbf:
    matrix:
      system: ${systems}
      model: ${rbf_models}
    cmd: koop cluster-rbf --system ${item.system} --model ${item.model}
    deps:
      - data/code/cluster-rbf-${item.system}.json
      - data/params/cluster-rbf-${item.system}-${item.model}.json
      - data/${item.system}/trajectories.zarr
    outs:
      - data/${item.system}/rbf/${item.model}.zarr

  train-rbf:
    matrix:
      system: ${systems}
      model: ${rbf_models}
    cmd: koop train --system ${item.system} --model ${item.model}
    deps:
      - data/code/train-${item.system}.json
      - data/params/train-${item.system}-${item.model}.json
      - data/${item.system}/trajectories.zarr
      - data/${item.system}/rbf/${item.model}.zarr
    outs:
      - data/${item.system}/models/${item.model}.zarr
    plots:
      - data/${item.system}/plots/${item.model}_train.csv:
          cache: false

  train:
    matrix:
      system: ${systems}
      model: ${models}
    cmd: koop train --system ${item.system} --model ${item.model}
    deps:
      - data/code/train-${item.system}.json
      - data/params/train-${item.system}-${item.model}.json
      - data/${item.system}/trajectories.zarr
    outs:
      - data/${item.system}/models/${item.model}.zarr
    plots:
      - data/${item.system}/plots/${item.model}_train.csv:
          cache: false

  train-ms:                  # <model>_ms: the one-step fit of <model> refined on rollouts
    matrix:
      system: ${systems}
      base: ${multistep}
    cmd: koop train --system ${item.system} --model ${item.base}_ms
    deps:
      - data/code/train-${item.system}.json
      - data/params/train-${item.system}-${item.base}_ms.json
      - data/${item.system}/trajectories.zarr
      - data/${item.system}/models/${item.base}.zarr
    outs:
      - data/${item.system}/models/${item.base}_ms.zarr
    plots:
      - data/${item.system}/plots/${item.base}_ms_train.csv:
          cache: false

  train-bl:                  # <base>_bl: the base's lift with a bilinear input term
    matrix:
      system: ${bilinear.entries}
      base: ${bilinear.bases}
    cmd: koop train --system ${item.system} --model ${item.base}_bl
    deps:
      - data/code/train-${item.system}.json
      - data/params/train-${item.system}-${item.base}_bl.json
      - data/${item.system}/trajectories.zarr
      - data/${item.system}/models/${item.base}.zarr
    outs:
      - data/${item.system}/models/${item.base}_bl.zarr
    plots:
      - data/${item.system}/plots/${item.base}_bl_train.csv:
          cache: false

  evaluate:
    foreach: ${systems}
    do:
      cmd: koop evaluate --system ${key}
      deps:
        - data/code/evaluate-${key}.json
        - data/params/evaluate-${key}.json
        - data/${key}/trajectories.zarr
        - data/${key}/models
      outs:
        - data/${key}/eval.zarr
      metrics:
        - data/${key}/metrics.json:
            cache: false
      plots:
        - data/${key}/curves:
            cache: false

  control:                   # closed loop through contact: the block's tracking, the peg's insertions
    foreach: ${control}      # one per control block, on the study entry it names (item.entry)
    do:
      cmd: koop control --control ${key}
      deps:
        - data/code/control-${key}.json
        - data/params/control-${key}.json
        - data/${item.entry}/trajectories.zarr
        - data/${item.entry}/models   # the Koopman models control.<name>.models plans with
      outs:
        - data/${key}/control
      metrics:
        - data/${key}/control_metrics.json:
            cache: false

  report:
    cmd: koop report
    deps:
      - data/code/report.json
      - data/params/report.json
      - data                 # every entry's artefacts and the sweep summaries (data/sweeps)
    outs:
      - reports/report.html:
          cache: false
      - reports/report.md:
          cache: false
