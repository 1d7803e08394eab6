# Smoke-sized study for CI (.ci/run): every stage of dvc.yaml in seconds.
seed: 0
systems: [block]
models: [rbf, rbf_uniform]
simulate:
  block: {n_train: 12, n_val: 4, duration: 1.0, dt: 0.01}
cluster_rbf:
  block: {n_centers: 20, n_centers_combined: 8, eps: 0.6, kmeans_n_init: 1}
train:
  device: cpu
  block:
    stride: 1
    rbf: {ridge: 1.0e-8}
    rbf_uniform: {ridge: 1.0e-8}
evaluate:
  horizons: [10, 50]
report:
  n_examples: 2
