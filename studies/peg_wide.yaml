# The peg_wide stress case (whole 0.4 s drops, any tilt: the wide task of the first study),
# a study of its own so that the default study (params.yaml) keeps its 30-minute budget on
# 2 cores. Run it in a branch or a copy of the repository:
#   cp studies/peg_wide.yaml params.yaml && dvc repro
# CI smoke-runs the same entry at smoke size (ci/smoke-params.yaml). Values are those of
# the study before the move (the physics of `simulate.peg` in params.yaml, resolved).
seed: 0
systems: {peg_wide: peg}
models: [freeze, cv, dmd, knn, knn_state, poly, dkn]
rbf_models: [rbf, rbf_large, rbf_uniform, combined]
multistep: [rbf, poly]
bilinear: {entries: [], bases: []}   # none here (dvc.yaml loops over bilinear and control)
control: {}
simulate:
  peg_wide:
    peg_width: 0.02
    peg_length: 0.06
    peg_mass: 0.1
    clearance: 0.001
    chamfer_width: 0.005
    chamfer_angle_deg: 50.0
    radius_c: 0.001
    radius_a: 0.001
    hole_depth: 0.04
    stiffness: 1.0e6
    damping: 200.0
    contact_model: kelvin_voigt
    hunt_crossley_damping: 1.5
    friction_coefficient: 0.4
    friction_velocity: 0.001
    gravity: 9.81
    drop_height: [0.002, 0.02]
    landing_fraction: [0.1, 0.9]
    tilt_max_deg: 3.0
    xdot_range: [0.0, 0.0]
    ydot_range: [0.0, 0.0]
    thetadot_range: [0.0, 0.0]
    settle_after_two_point: null
    domain_tilt_max_deg: null
    wedge_slide_max: 0.0005
    n_train: 300
    n_val: 60
    duration: 0.4
    dt: 0.0001
    integrator: fast
    rtol: 1.0e-08
    atol: 1.0e-10
    velocity_atol: 1.0e-08
cluster_rbf:
  peg_wide:
    rbf: {n_centers: 250, eps: 2.0, placement: kmeans}
    rbf_large: {n_centers: 500, eps: 0.5, placement: contact, kmeans_n_init: 1}
    rbf_uniform: {n_centers: 250, eps: 2.0, placement: uniform}
    combined: {n_centers: 50, eps: nearest, placement: contact}
train:
  peg_wide:
    stride: 5
    rbf_large: {ridge: 1.0e-08}
    dkn: {n_observables: 250, windows_per_epoch: 4096, max_epochs: 6}
    combined: {windows_per_epoch: 4096, max_epochs: 6}
evaluate:
  confidence: 0.95
  horizons: [10, 50, 100, 200]
  n_boot: 2000
report: {n_examples: 3}
