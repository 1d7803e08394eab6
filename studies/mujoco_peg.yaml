# The peg and chamfer of the paper simulated in MuJoCo (koopcli/systems/mujoco/peg_chamfer.xml,
# README "Your own system"): a study of its own beside the default one, whose 30-minute
# budget is full. Run it in a branch or a copy of the repository:
#   pip install -e '.[mujoco]' && cp studies/mujoco_peg.yaml params.yaml && dvc repro
# tests/test_mujoco.py runs this file end to end at a smaller size. For your own scene, set
# mjcf, the qpos/qvel of the state and their box, the pose and the actuators.
seed: 0
systems: {peg_mj: mujoco}
models: [freeze, cv, dmd, knn, knn_state, poly]
rbf_models: [rbf]
multistep: [rbf]
bilinear: {entries: [], bases: []}   # none here (dvc.yaml loops over bilinear and control)
control: {}
simulate:
  peg_mj:
    mjcf: null                    # null: the shipped peg scene; else a path to your MJCF
    state_qpos: [0, 1, 2]         # x, z (m), theta (rad) of the peg
    state_qvel: [0, 1, 2]
    state_names: [x, z, theta, xdot, zdot, thetadot]
    state_units: [m, m, rad, m/s, m/s, rad/s]
    pose: [x, z, theta]
    qpos_low: [-0.004, 0.032, -0.05]   # peg bottom 2..20 mm above the hole, tilt < 3 deg
    qpos_high: [0.004, 0.05, 0.05]
    qvel_low: [0.0, 0.0, 0.0]
    qvel_high: [0.0, 0.0, 0.0]
    timestep: 0.0005              # s, MuJoCo's step
    dt: 0.002                     # s, output interval (4 MuJoCo steps)
    duration: 0.3                 # s
    n_train: 200
    n_val: 50
cluster_rbf:
  peg_mj:
    rbf: {n_centers: 100, eps: 0.5, placement: contact, kmeans_n_init: 2}
train:
  peg_mj:
    stride: 2
    knn: {k: 5}
    poly: {degree: 3}
    rbf: {ridge: 1.0e-6}
evaluate: {horizons: [10, 25, 75], n_boot: 1000, measured: {horizons: [10, 20, 50]}}
