# Your own system from recorded trajectories: a folder of CSV files, one trajectory each
# (README, "Your own system"). A study of its own beside the default one; run it in a branch
# or a copy of the repository, with your recordings under recordings/oscillator/:
#   cp studies/recorded_example.yaml params.yaml && dvc repro
# tests/test_recorded.py runs this file end to end on recordings it makes.
seed: 0
systems: {oscillator: recorded}
models: [freeze, cv, dmd, knn, poly]
rbf_models: [rbf]
multistep: [rbf]
bilinear: {entries: [], bases: []}   # none here (dvc.yaml loops over bilinear and control)
control: {}
simulate:
  oscillator:
    path: recordings/oscillator   # a folder of *.csv (or an .npz, .zarr, .h5 file)
    time: t                       # the time column, s (header "t [s]")
    states: [q, qdot]             # state columns, in the order of x
    units: [m, m/s]               # checked against units in the header ("q [m]")
    pose: [q]                     # the headline error
    inputs: [force]               # u at row k acts from sample k to k + 1
    input_units: [N]
    val_every: 5                  # every 5th file (sorted by name) is held out
    # source_sha256: sha256:...   # pin the data (`koop simulate` prints it); see README
cluster_rbf:
  oscillator:
    rbf: {n_centers: 20, eps: nearest, placement: kmeans, kmeans_n_init: 2}
train:
  oscillator:
    stride: 1
    knn: {k: 3}
    poly: {degree: 3}
    rbf: {ridge: 1.0e-8}
evaluate: {horizons: [10, 50], n_boot: 500, measured: {horizons: [5, 10, 20]}}
