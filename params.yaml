# koop study parameters. Every key is validated (koopcli/params.py); a typo is an error.
# Units are SI. DVC stages read only the keys they declare (dvc.yaml), so changing e.g.
# cluster_rbf.block.n_centers reruns cluster-rbf@block and what follows, not simulate.
seed: 0                      # root seed; each stage derives its own stream from it
systems: [block]             # systems in the study (block, peg)
models: [rbf, rbf_uniform]   # model families (rbf, rbf_uniform, dkn, combined)

simulate:
  block:                     # sliding block on a spring, Stribeck friction (paper sec. VI)
    mass: 1.0                # m, kg
    stiffness: 10.0          # k, N/m (spring to the origin)
    # Simscape "Translational Friction" parameters; its defaults (F_brk=25 N, F_c=20 N,
    # f_v=100 N s/m, v_brk=0.1 m/s) make a 1 kg block overdamped (10 ms viscous time
    # constant, it only creeps). These give real slide, stop and stick instead:
    breakaway_force: 4.905   # F_brk, N (0.5 m g)
    coulomb_force: 3.924     # F_c, N (0.4 m g)
    viscous_coefficient: 0.5 # f_v, N s/m
    breakaway_velocity: 0.1  # v_brk, m/s; v_st = sqrt(2) v_brk, v_c = v_brk / 10
    position_range: [-2.0, 2.0]  # initial x box, m
    velocity_range: [-2.0, 2.0]  # initial xdot box, m/s
    n_train: 400             # training trajectories (EDMD error falls with more data)
    n_val: 50                # held-out validation trajectories
    duration: 3.0            # s per trajectory
    dt: 0.01                 # output sample interval, s
    method: LSODA            # stiff-capable integrator, analytic Jacobian
    rtol: 1.0e-8
    atol: 1.0e-10

cluster_rbf:
  block:
    n_centers: 225           # EDMD-RBF centres (paper: 225)
    n_centers_combined: 50   # combined DKN+RBF centres
    eps: 0.6                 # RBF dilation, standardised units (swept: 0.3..2; the
                             # "nearest" rule gives 0.17, too narrow for long rollouts)
    eps_combined: nearest
    kmeans_n_init: 4
    max_samples: 50000       # training states subsampled for k-means

train:
  device: auto               # torch device for dkn/combined: auto | cpu | cuda
  block:
    stride: 1                # model step = stride * simulate.block.dt
    rbf:
      ridge: 1.0e-10         # Tikhonov weight relative to mean diag of Z^T Z (SVD solve)
    rbf_uniform:
      ridge: 1.0e-10

evaluate:
  confidence: 0.95           # Student-t interval over validation trajectories
  horizons: [10, 50, 100, 300]   # model steps h for the RMSE over steps 1..h
  timing_repeats: 3

report:
  n_examples: 3              # validation runs drawn per example figure
