# The seed paper's own set-up: Perodua Myvi (Table 1 masses, 1320 kg), Table 1 initial k and c,
# a 50 kN force step on the front mass for 0.5 s, PSO Ni = 80, Np = 40, iw = 0.9.
# The paper does not give its bounds; these are read off Table 2 (values end on 50 and 100
# kN/m or kN*s/m, element 1 lower). SI units.
/**:
  ros__parameters:
    acd: ''
    model:
      preset: mkm7
      scale_to_test_mass: false  # keep the Myvi masses
    scenario:
      kind: force
      force_N: 50000.0
      duration_s: 0.5
      dt_s: 0.001
    objective:
      window_end_s: 0.0
      deformation_weight: 0.0
      weights:                   # each signal normalised by its data RMS; error in m/s²
        body_accel: 1.0          # m1 vs the body accelerometers (the error is expressed in it)
        barrier_force: 0.0       # barrier scenario: sum m_i a_i vs the summed load cells
        engine_accel: 0.0        # the engine mass (mkm7: m4) vs the engine accelerometers
    bounds:
      k_min: [10000.0, 50000.0, 50000.0, 50000.0, 50000.0, 50000.0]
      k_max: [100000.0]
      c_min: [10000.0, 50000.0, 50000.0, 50000.0, 50000.0, 50000.0]
      c_max: [100000.0]
      log_space: true
    polish:                      # after the PSO: bounded least squares in log space
      method: lsq                # 'none' = the paper's PSO alone (mkm study uses it)
      starts: 4                  # the swarm best + 3 other good distinct particles
      max_iterations: 60         # residual evaluations per start
    pso:
      particles: 40
      iterations: 80
      inertia: 0.9
      c1: 2.0
      c2: 2.0
      velocity_limit: 0.5
      seed: 1
    k1: 30000.0
    k2: 600000.0
    k3: 800000.0
    k4: 100000.0
    k5: 500000.0
    k6: 90000.0
    c1: 70000.0
    c2: 10000.0
    c3: 6000.0
    c4: 10000.0
    c5: 80000.0
    c6: 70000.0
