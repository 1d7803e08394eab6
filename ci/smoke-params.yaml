# Smoke-sized study for CI (.ci/run): every stage of dvc.yaml, both systems, in minutes.
seed: 0
systems: [block, peg]
models: [rbf, rbf_uniform, dkn, combined]
simulate:
  block: {n_train: 12, n_val: 4, duration: 1.0, dt: 0.01}
  peg: {n_train: 8, n_val: 3, duration: 0.1, dt: 1.0e-4}
cluster_rbf:
  block: {n_centers: 20, n_centers_combined: 8, eps: 0.6, kmeans_n_init: 1}
  peg: {n_centers: 20, n_centers_combined: 8, kmeans_n_init: 1}
train:
  device: cpu
  block:
    stride: 1
    rbf: {ridge: 1.0e-10}
    rbf_uniform: {ridge: 1.0e-10}
    dkn: {n_observables: 4, hidden_widths: [8], k: 3, max_epochs: 2, windows_per_epoch: 64, batch_size: 32}
    combined: {n_observables: 4, hidden_widths: [8], k: 3, max_epochs: 2, windows_per_epoch: 64, batch_size: 32}
  peg:
    stride: 5
    rbf: {ridge: 1.0e-10}
    rbf_uniform: {ridge: 1.0e-10}
    dkn: {n_observables: 4, hidden_widths: [8], k: 3, max_epochs: 2, windows_per_epoch: 64, batch_size: 32}
    combined: {n_observables: 4, hidden_widths: [8], k: 3, max_epochs: 2, windows_per_epoch: 64, batch_size: 32}
evaluate:
  horizons: [10, 50]
report:
  n_examples: 2
