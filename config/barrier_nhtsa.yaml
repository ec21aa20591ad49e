# Default bench config: the 7-mass MKM fitted to a vehicle-into-rigid-barrier test.
# ROS 2 parameter YAML; '/**' applies to every node (simulator, optimizer) and to `mkm --config`.
# SI units: N/m, N*s/m, kg, m, s, m/s^2.
/**:
  ros__parameters:
    acd: ''                      # '' = bundled NHTSA test 10146 (2018 Toyota Camry, 15.86 m/s)
    model:
      preset: mkm7               # paper's 7 masses; proportions kept...
      scale_to_test_mass: true   # ...and scaled to the ACD test_mass_kg (1719 kg here)
    scenario:
      kind: barrier              # all masses at v0 into a rigid barrier; contact cannot pull
      v0_mps: 0.0                # 0 = impact_speed_mps of the ACD
      duration_s: 0.0            # 0 = to the end of the ACD window
      dt_s: 0.001                # 1 kHz output
    objective:
      window_end_s: 0.0          # 0 = whole ACD record after contact
      deformation_weight: 0.0    # weight of the crush (normalised like the signals below)
      weights:                   # each signal normalised by its data RMS; error in m/s²
        body_accel: 1.0          # m1 vs the body accelerometers (the error is expressed in it)
        barrier_force: 1.0       # sum m_i a_i vs the summed load cells, where the ACD has them
        engine_accel: 0.0        # the engine mass (mkm7: m4) vs the engine accelerometers
    bounds:                      # wide enough for real barrier tests, searched in log space
      k_min: [10000.0]
      k_max: [1.0e+08]
      c_min: [100.0]
      c_max: [1000000.0]
      log_space: true
    polish:                      # after the PSO: bounded least squares in log space
      method: lsq                # 'none' = the paper's PSO alone (mkm study uses it)
      starts: 4                  # the swarm best + 3 other good distinct particles
      max_iterations: 60         # residual evaluations per start
    pso:                         # the paper's settings
      particles: 40
      iterations: 80
      inertia: 0.9
      c1: 2.0
      c2: 2.0
      velocity_limit: 0.5
      seed: 1
    # starting / current values of the simulator (Table 1 of the paper)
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
