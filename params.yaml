# koop study parameters. Every key is validated (koopcli/params.py); a typo is an error.
# Units are SI. Each DVC stage depends on the keys it reads (data/params/<stage>.json, written
# by the `params` stage), so a change reruns exactly the stages it touches (e.g.
# cluster_rbf.peg.rbf.eps: cluster-rbf@peg-rbf and train-rbf@peg-rbf, then evaluate@peg,
# what else reads its models, and the report).
seed: 0                      # root seed; each stage derives its own stream from it
systems:                     # study entry -> system module (koopcli/systems)
  block: block               # sliding block, Stribeck friction (paper sec. VI)
  block_u: block             # the block driven by a random force u: EDMDc, DKN with B
  peg: peg                   # peg on the chamfer in the paper's regime (sec. V)
  peg_u: peg                 # the peg under a recorded random force at its centre of mass
models: [freeze, cv, dmd, knn, knn_state, poly, dkn]          # models that lift without an RBF set
rbf_models: [rbf, rbf_large, rbf_uniform, combined]   # each lifts with its own RBF set
multistep: [rbf, rbf_large, poly, dkn, combined]   # each adds <model>_ms: its fit refitted in
                             # modal form on multi-step rollouts, same lift
bilinear:                    # inputs through the lift: <base>_bl, z+ = K z + B u + sum u_i N_i z
  entries: [block_u, peg_u]  # the entries with recorded inputs
  bases: [dmd, rbf, poly, dkn, combined]   # each keeps its base's lift (deep: the learned one)

# simulate.<entry>: the entry's physics, initial box and task window. A variant merges its
# base (`<<: *peg`) and states only what differs; `koop params simulate.peg_u` prints every
# resolved key. (`dvc exp run -S` writes a variant's inherited keys out, same values.)
simulate:
  block: &block
    mass: 1.0                # m, kg
    stiffness: 10.0          # k, N/m (spring to the origin)
    # Simscape "Translational Friction" with F_brk = 0.5 m g, F_c = 0.4 m g: real slide,
    # stop and stick (its own defaults make a 1 kg block overdamped).
    breakaway_force: 4.905   # F_brk, N
    coulomb_force: 3.924     # F_c, N
    viscous_coefficient: 0.5 # f_v, N s/m
    breakaway_velocity: 0.1  # v_brk, m/s; v_st = sqrt(2) v_brk, v_c = v_brk / 10
    position_range: [-2.0, 2.0]  # initial x box, m
    velocity_range: [-2.0, 2.0]  # initial xdot box, m/s
    n_train: 400
    n_val: 50
    duration: 3.0            # s per trajectory
    dt: 0.01                 # output sample interval, s
    integrator: LSODA         # as the peg calls it
    rtol: 1.0e-8
    atol: 1.0e-10
  block_u:                   # the block of `block` under a recorded random force (issue 12)
    <<: *block
    excitation:              # piecewise-constant force, |u| <= 2 F_brk, recorded as u
      u_max: [9.81]          # N
      hold_range: [0.05, 0.5]  # s
      p_zero: 0.2            # share of zero-force holds: the block also stops and sticks
    n_train: 200
  peg: &peg                  # the paper's regime: small tilts, scored to the first two-point contact
    peg_width: 0.02          # w, m
    peg_length: 0.06         # L, m
    peg_mass: 0.1            # kg
    clearance: 1.0e-3        # hole width - peg width, m
    chamfer_width: 5.0e-3    # A to C, horizontal, m
    chamfer_angle_deg: 50.0  # from the horizontal, deg (paper: 50)
    radius_c: 1.0e-3         # rounding of the hole edge C (Fig. 4), m
    radius_a: 1.0e-3         # rounding of the chamfer top A, m
    hole_depth: 0.04         # m
    stiffness: 1.0e6         # contact spring k, N/m
    damping: 200.0           # contact damper c, N s/m
    contact_model: kelvin_voigt
    hunt_crossley_damping: 1.5
    friction_coefficient: 0.4
    friction_velocity: 1.0e-3     # tanh regularisation slip speed, m/s
    gravity: 9.81
    drop_height: [0.002, 0.02]    # landing corner above the chamfer, m
    landing_fraction: [0.1, 0.9]  # where above the chamfer, C (0) to A (1)
    tilt_max_deg: 3.0             # initial tilt in +-3 deg (paper)
    xdot_range: [0.0, 0.0]
    ydot_range: [0.0, 0.0]
    thetadot_range: [0.0, 0.0]
    settle_after_two_point: 0.005 # task window ends 5 ms after the first two-point contact, s
    domain_tilt_max_deg: 20.0     # beyond: out of the study's domain (counted, window cut)
    wedge_slide_max: 5.0e-4       # less downward travel than this in the settle: wedged, m
    n_train: 2000
    n_val: 240
    duration: 0.2            # s per drop (the first two-point contact comes at 0.07-0.18 s)
    dt: 1.0e-4               # output interval, s
    integrator: fast
    rtol: 1.0e-8
    atol: 1.0e-10
    velocity_atol: 1.0e-8
  peg_u:                     # the paper's regime under a gripper force (Fx, Fy) at the centre of mass
    <<: *peg
    excitation:              # piecewise-constant force: guides, never lifts (weight 0.98 N)
      u_max: [0.3, 0.5]      # |Fx|, |Fy|, N
      hold_range: [0.01, 0.05] # s: 4-20 levels per drop
      step_multiple: 5       # levels change on model steps (train.peg_u.stride)
    n_train: 400
    n_val: 80
cluster_rbf:
  block:
    rbf: {n_centers: 225, eps: 0.6, placement: kmeans, kmeans_n_init: 4}
    rbf_large: {n_centers: 500, eps: 0.4, placement: kmeans, kmeans_n_init: 1}
    rbf_uniform: {n_centers: 225, eps: 0.6, placement: uniform}
    combined: {n_centers: 50, eps: nearest, placement: kmeans, kmeans_n_init: 4}
  block_u:
    rbf: {n_centers: 225, eps: 0.6, placement: kmeans, kmeans_n_init: 4}
    rbf_large: {n_centers: 500, eps: 0.4, placement: kmeans, kmeans_n_init: 1}
    rbf_uniform: {n_centers: 225, eps: 0.6, placement: uniform}
    combined: {n_centers: 50, eps: nearest, placement: kmeans, kmeans_n_init: 4}
  peg:                       # eps swept 0.25..2 at 250 centres (benchmarks/README.md)
    rbf: {n_centers: 250, eps: 0.5, placement: kmeans, replicates: 3}   # = combined's size
    rbf_large: {n_centers: 500, eps: 0.5, placement: contact, kmeans_n_init: 1, replicates: 3}
    rbf_uniform: {n_centers: 250, eps: 0.5, placement: uniform, replicates: 3}
    combined: {n_centers: 50, eps: nearest, placement: contact, replicates: 3}  # paper: near contact
  peg_u:                     # one replicate each: a smaller study beside the peg's
    rbf: {n_centers: 250, eps: 0.5, placement: kmeans}
    rbf_large: {n_centers: 500, eps: 0.5, placement: contact, kmeans_n_init: 1}
    rbf_uniform: {n_centers: 250, eps: 0.5, placement: uniform}
    combined: {n_centers: 50, eps: nearest, placement: contact}
train:                       # only what the study sets: a model without a block takes its
  # code defaults, which `koop params train.<entry>.<model>` prints with what each key means
  # (sweep one: -S '+train.<entry>.<model>.<key>=value'). The defaults: knn and knn_state
  # average the k = 5 nearest training drops / samples (knn ignores u: the yardstick of what
  # knowing the input is worth); cv advances positions at the held velocity; freeze holds the
  # state (no B); dmd, rbf and poly fit with ridge 1e-10 (relative), spectral radius bounded
  # by 1, poly of degree 3; <base>_ms refits its base's K (and B) in modal form on
  # multi-step rollouts from rest and from measured states (same lift);
  # <base>_bl refits auto: [K B N] jointly, or N on the base's residual, each with its input
  # term scaled 1..0, the best on training rollouts kept.
  block:
    stride: 1                # model step = stride * simulate.block.dt
    poly: {degree: 5}
    dkn:                     # 250 learned observables, as the peg's (the paper's text says
      n_observables: 250     # 1000, its Fig. 10b 50; 1000 cost 80 s of the 30-minute budget
      windows_per_epoch: 2048  # and a 1003-wide modal fit, for 0.054 against rbf's 0.025)
      max_epochs: 30         # a cap: early stopping (patience 5) on the refitted model ends it
    combined:                # 200 learned observables (Table I) + the RBF set, gamma_rbf 0.1
      windows_per_epoch: 4096
      max_epochs: 40
  block_u:                   # with inputs: EDMD fits [K B] (EDMDc), the deep models learn B
    stride: 1                # inputs are held one output interval: stride 1
    poly: {degree: 5}
    dkn:                     # 200 learned (not block's 1000): the 30-minute budget
      windows_per_epoch: 2048
      max_epochs: 40
    combined:
      windows_per_epoch: 2048
      max_epochs: 40
  peg:
    stride: 5                # model step 0.5 ms
    dkn:                     # k = 20 steps per window (Table I: 10 ms at 0.5 ms steps)
      n_observables: 250     # same lifted size as rbf (250) and combined (200 + 50)
      windows_per_epoch: 4096
      max_epochs: 40         # a cap: early stopping on the refitted model ends each fit
      replicates: 3
    combined:                # one fit per replicate of its RBF set (3); 200 observables
      windows_per_epoch: 4096
      max_epochs: 40
  peg_u:                     # with inputs: EDMDc, and the deep models learn B
    stride: 5
    dkn: {n_observables: 250, windows_per_epoch: 4096, max_epochs: 40}   # one seed: budget
    combined: {windows_per_epoch: 4096, max_epochs: 40}
control:                     # closed-loop control stages by name, each on the entry it names
  block_u:                   # `koop params control.block_u` lists every setting
    entry: block_u           # the block's tracking, on the block under recorded forces
    # one Koopman MPC per model trained on block_u's inputs; poly_bl is planned by the
    # bilinear SQP (rbf_bl: 7 ms a step, 50 s of the stage, left out for the 30-min budget);
    # dmd (linear on [x, 1], no lift): does the lift matter for control?
    models: [rbf, rbf_large, combined, poly, poly_bl, dmd, rbf_ms, combined_ms]
  peg_u:                     # Koopman MPC guides the peg into the hole; `koop params control.peg_u`
    entry: peg_u             # the insertion decided in flight (the easy case)
    task: peg                # 50 tasks of 0.15 s, MPPI reference on all of them: ~1 min on 2 cores
    # <base>_bl: bilinear, planned by a linearised QP about the last plan (1.4 ms a step at
    # n_lift 84, 5.6 ms at 257: rbf_bl, 45/50 when tried, is left out for the 30-min budget)
    models: [rbf, rbf_large, rbf_uniform, poly, combined, dkn, rbf_ms, poly_ms, dmd, dmd_bl,
             poly_bl]
  peg_u_contact:             # the insertion decided in contact (docs/control.md): starts on the
    entry: peg_u             # upper chamfer, tilted 2-3 deg, success only upright (|tilt| <= 1 deg)
    task: peg_contact        # at 8 mm; `koop params control.peg_u_contact` lists every setting
    n_tasks: 100             # Wilson half-widths under 10 points
    start_fraction: [0.5, 0.9]   # C (0) to A (1): a passive slide from the upper half pivots
    tilt_min_deg: 2.0
    tilt_max_deg: 3.0        # the training drops' +-3 deg
    tilt_tol_deg: 1.0
    q: [1.0e+6, 1.0e+4, 1.0e+4, 10.0, 10.0, 0.1]   # the tilt weighs 10x the in-flight task's
    # every Koopman MPC of the study on peg_u, the modal multi-step fits included; the
    # bilinear rbf_bl and combined_bl (5-7 ms a step) are left out for the 30-min budget
    models: [rbf, rbf_large, rbf_uniform, poly, combined, dkn, rbf_ms, rbf_large_ms, poly_ms,
             dkn_ms, combined_ms, dmd, dmd_bl, poly_bl, dkn_bl]

evaluate:
  confidence: 0.95           # Student-t and bootstrap intervals over validation drops
  horizons: [10, 50, 100, 200]   # model steps h; plus "to_end": up to each drop's eval_end
  n_boot: 2000

report:
  n_examples: 3              # validation runs drawn per example figure
