# Smoke-sized study for CI (.ci/run): every stage of dvc.yaml on both systems, in minutes
# (the autonomous block, peg_wide and peg_u entries and the rbf_large/rbf_uniform sets run the
# same code paths as block_u and peg; the smoke peg records forces, so its models learn a B
# for the contact task's control stage).
seed: 0
systems: {block_u: block, peg: peg}   # block_u: the block's code paths plus inputs and control
models: [freeze, cv, dmd, knn, knn_state, poly, dkn]
rbf_models: [rbf, combined]
multistep: [rbf, poly, dkn]   # dkn_ms: the modal fit of a deep lift, end to end
bilinear: {entries: [block_u], bases: [dmd, rbf, combined]}
simulate:
  block_u: {n_train: 12, n_val: 4, duration: 1.0, dt: 0.01, excitation: {u_max: [9.81]}}
  peg: {n_train: 10, n_val: 4, duration: 0.2, dt: 1.0e-4,   # forced, for the contact task
        excitation: {u_max: [0.3, 0.5], hold_range: [0.01, 0.05], step_multiple: 5}}
cluster_rbf:
  block_u:
    rbf: {n_centers: 20, eps: 0.6, placement: kmeans, kmeans_n_init: 1}
    combined: {n_centers: 8, eps: nearest, placement: kmeans, kmeans_n_init: 1}
  peg:
    rbf: {n_centers: 20, eps: 2.0, placement: kmeans, kmeans_n_init: 1, replicates: 2}
    combined: {n_centers: 8, eps: nearest, placement: contact, kmeans_n_init: 1,
               replicates: 2}
train:
  block_u:
    stride: 1
    knn_state: {k: 2}
    rbf_ms: {max_iters: 2, n_drops: 8}
    poly_ms: {max_iters: 2, n_drops: 8}
    dkn_ms: {max_iters: 2, n_drops: 8}
    knn: {k: 2}
    poly: {degree: 3}
    rbf: {ridge: 1.0e-10}
    dkn: {n_observables: 4, hidden_widths: [8], k: 3, max_epochs: 2, windows_per_epoch: 64,
          batch_size: 32, device: cpu}
    combined: {n_observables: 4, hidden_widths: [8], k: 3, max_epochs: 2, windows_per_epoch: 64,
               batch_size: 32, device: cpu}
  peg:
    stride: 5
    knn_state: {k: 2}
    rbf_ms: {max_iters: 2, n_drops: 8}
    poly_ms: {max_iters: 2, n_drops: 8}
    dkn_ms: {max_iters: 2, n_drops: 8}
    knn: {k: 2}
    poly: {degree: 2}
    rbf: {ridge: 1.0e-10}
    dkn: {n_observables: 4, hidden_widths: [8], k: 3, max_epochs: 2, windows_per_epoch: 64,
          batch_size: 32, device: cpu, replicates: 2}
    combined: {n_observables: 4, hidden_widths: [8], k: 3, max_epochs: 2, windows_per_epoch: 64,
               batch_size: 32, device: cpu}
control:
  block_u: {entry: block_u, models: [rbf, combined], n_tasks: 4, n_inside: 2, run_duration: 0.5,
            pid_kp: [20, 100], pid_ki: [0, 50], pid_kd: [3, 10], pid_n_tasks: 2}
  peg_contact:               # the peg's insertion decided in contact, tiny (docs/control.md)
    {entry: peg, task: peg_contact, models: [dmd, rbf], n_tasks: 4, run_duration: 0.05,
     pd_n_tasks: 2, pd_kp: [120], pd_kd: [3], pd_k_theta: [0, 10], pd_fy: [-0.5],
     ref_n_tasks: 2, ref_horizon: 10, ref_samples: 8}
evaluate:
  horizons: [10, 20]
  n_boot: 200
report:
  n_examples: 2
