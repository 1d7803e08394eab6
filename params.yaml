# koop study parameters. Every key is validated (koopcli/params.py); a typo is an error.
# Units are SI. DVC stages read only the keys they declare (dvc.yaml), so changing e.g.
# cluster_rbf.block.n_centers reruns cluster-rbf@block and what follows, not simulate.
seed: 0                      # root seed; each stage derives its own stream from it
systems: [block, peg]        # systems in the study (block, peg)
models: [rbf, rbf_uniform, dkn, combined]   # model families in the study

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
  peg:                       # peg dropped on a 50-degree chamfer (paper sec. V)
    peg_width: 0.02          # w, m
    peg_length: 0.06         # L, m; inertia m (w^2 + L^2) / 12
    peg_mass: 0.1            # kg
    clearance: 1.0e-3        # hole width - peg width, m (must be > 0)
    chamfer_width: 5.0e-3    # horizontal extent of each chamfer, A to C, m
    chamfer_angle_deg: 50.0  # from the horizontal, deg (paper: 50)
    radius_c: 1.0e-3         # rounding of the hole edge C (Fig. 4), m
    radius_a: 1.0e-3         # rounding of the chamfer top A, m
    hole_depth: 0.04         # hole bottom below the top surface, m
    stiffness: 1.0e6         # viscoelastic contact spring k, N/m
    damping: 200.0           # contact damper c, N s/m (Kelvin-Voigt, clamped at zero)
    contact_model: kelvin_voigt   # or hunt_crossley
    hunt_crossley_damping: 1.5    # alpha, s/m (hunt_crossley only)
    friction_coefficient: 0.4     # mu in F = mu N along the tangent
    friction_velocity: 1.0e-3     # tanh regularisation slip speed, m/s
    gravity: 9.81            # m/s^2 along -y
    drop_height: [0.002, 0.02]      # landing corner height above the chamfer, m
    landing_fraction: [0.1, 0.9]    # where above the chamfer, C (0) to A (1)
    tilt_max_deg: 3.0        # initial tilt in [-3, 3] deg (paper: +-3 deg)
    xdot_range: [0.0, 0.0]   # initial velocities (dropped from rest by default)
    ydot_range: [0.0, 0.0]
    thetadot_range: [0.0, 0.0]
    n_train: 300             # training drops
    n_val: 60                # validation drops
    duration: 0.4            # s per drop
    dt: 1.0e-4               # output interval, s: an impact spans about 10 samples
    integrator: fast         # fast (compiled RODAS, all cores) | lsoda | radau (reference)
    rtol: 1.0e-8
    atol: 1.0e-10            # on x, y, theta
    velocity_atol: 1.0e-8    # on the velocities

cluster_rbf:
  block:
    n_centers: 225           # EDMD-RBF centres (paper: 225)
    n_centers_combined: 50   # combined DKN+RBF centres
    eps: 0.6                 # RBF dilation, standardised units (swept: 0.3..2; the
                             # "nearest" rule gives 0.17, too narrow for long rollouts)
    eps_combined: nearest
    kmeans_n_init: 4
    max_samples: 50000       # training states subsampled for k-means
  peg:
    n_centers: 250           # RBF-only model: same lifted size as the combined one
    n_centers_combined: 50   # combined DKN+RBF (Table I: 50)
    eps: 2.0                 # swept 0.3..4 (rule 'nearest' gives 0.63): best long-horizon
    eps_combined: nearest
    kmeans_n_init: 2
    max_samples: 50000

train:
  device: auto               # torch device for dkn/combined: auto | cpu | cuda
  block:
    stride: 1                # model step = stride * simulate.block.dt
    rbf:
      ridge: 1.0e-10         # Tikhonov weight relative to mean diag of Z^T Z (SVD solve)
    rbf_uniform:
      ridge: 1.0e-10
    dkn:                     # Deep Koopman Network: z = [x, g(x)], K learned (eq. 4)
      n_observables: 1000    # the paper's 1000-observable block DKN
      hidden_widths: [128, 128]
      activation: elu
      k: 20                  # training horizon, model steps (Table I)
      gamma_y: 1.0           # state error weight (Table I)
      gamma_g: 0.1           # learned-observable error weight (Table I)
      gamma_d: 0.95          # time decay per step (Table I)
      lr: 1.0e-3
      batch_size: 128
      windows_per_epoch: 8192
      max_epochs: 25         # ~10 s per epoch at 1000 observables on 2 cores
      patience: 8            # early stopping on the held-out multi-step loss
      val_fraction: 0.1
      spectral_radius_max: 1.0   # eigenvalues of K kept on or inside the unit circle
      refit: true            # least-squares refit of K on the learned lift (stabler rollouts)
    combined:                # DKN + fixed k-means RBFs in the lift (sec. IV)
      n_observables: 200     # Table I
      hidden_widths: [128, 128]
      activation: elu
      k: 20
      gamma_y: 1.0
      gamma_g: 0.1
      gamma_rbf: 0.1         # RBF-observable error weight (Table I)
      gamma_d: 0.95
      lr: 1.0e-3
      batch_size: 128
      windows_per_epoch: 8192
      max_epochs: 100
      patience: 8
      val_fraction: 0.1
      spectral_radius_max: 1.0
      refit: true
  peg:
    stride: 5                # model step 0.5 ms: an impact spans a few steps, k reaches past it
    rbf:
      ridge: 1.0e-10
    rbf_uniform:
      ridge: 1.0e-10
    dkn:                     # Deep Koopman Network: z = [x, g(x)], K learned (eq. 4)
      n_observables: 250     # same lifted size as rbf (250) and combined (200 + 50)
      hidden_widths: [128, 128]
      activation: elu
      k: 20                  # training horizon, model steps (Table I)
      gamma_y: 1.0           # state error weight (Table I)
      gamma_g: 0.1           # learned-observable error weight (Table I)
      gamma_d: 0.95          # time decay per step (Table I)
      lr: 1.0e-3
      batch_size: 128
      windows_per_epoch: 8192
      max_epochs: 100        # ~1.5 s per epoch on 2 cores
      patience: 8            # early stopping on the held-out multi-step loss
      val_fraction: 0.1
      spectral_radius_max: 1.0   # eigenvalues of K kept on or inside the unit circle
      refit: true            # least-squares refit of K on the learned lift (stabler rollouts)
    combined:                # DKN + fixed k-means RBFs in the lift (sec. IV)
      n_observables: 200     # Table I
      hidden_widths: [128, 128]
      activation: elu
      k: 20
      gamma_y: 1.0
      gamma_g: 0.1
      gamma_rbf: 0.1         # RBF-observable error weight (Table I)
      gamma_d: 0.95
      lr: 1.0e-3
      batch_size: 128
      windows_per_epoch: 8192
      max_epochs: 100
      patience: 8
      val_fraction: 0.1
      spectral_radius_max: 1.0
      refit: true

evaluate:
  confidence: 0.95           # Student-t interval over validation trajectories
  horizons: [10, 50, 100, 300]   # model steps h for the RMSE over steps 1..h
  timing_repeats: 3

report:
  n_examples: 3              # validation runs drawn per example figure
