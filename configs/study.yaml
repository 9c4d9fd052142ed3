# The studies run by `make reproduce-all` (flexjoint reproduce): the report's study and the
# harmonic-drive study, as matrices of scenarios x cases x designs. Paths are relative to this
# file; every run writes <results>/<name>.h5.
results: ../results

collect:                                   # sec. 4: datasets from the true plant
  - {config: learning/collect_small.yaml, out: data/small.h5}       # 20 open-loop points
  - {config: learning/collect_rich.yaml, out: data/rich.h5}         # 100 incl. exciting/extreme
  - {config: learning/collect_hd_small.yaml, out: data/hd_small.h5} # the same, harmonic drive
  - {config: learning/collect_hd_rich.yaml, out: data/hd_rich.h5}
  - {config: learning/collect_hardening_rich.yaml, out: data/hardening_rich.h5}

train:                                     # sec. 4.3: GP vs NN, stored as data
  - {config: learning/train.yaml, data: data/small.h5, out: models/small.h5}
  - {config: learning/train.yaml, data: data/rich.h5, out: models/rich.h5}
  - {config: learning/train_hd.yaml, data: data/hd_small.h5, out: models/hd_small.h5}
  - {config: learning/train_hd.yaml, data: data/hd_rich.h5, out: models/hd_rich.h5}
  # L4: GP vs NN on the full psi of the harmonic-drive and hardening laws (no prior)
  - {config: learning/train.yaml, data: data/hd_rich.h5, out: models/hd_rich_full.h5}
  - {config: learning/train.yaml, data: data/hardening_rich.h5, out: models/hardening_rich.h5}

matrices:
  - name: report                           # sec. 6: 5 scenarios x 2 cases, the report's design
    base: experiments/case1_nominal.yaml
    run_name: "{case}_{scenario}"
    axes:
      case: [cases/case1.yaml, cases/case2.yaml]
      scenario: [scenarios/nominal.yaml, scenarios/wrong_stiffness.yaml,
                 scenarios/offline_gp_small.yaml, scenarios/offline_gp_rich.yaml,
                 scenarios/online_gp.yaml]
  - name: report_3s                        # the report's design, run until it settles
    base: experiments/case1_nominal.yaml
    set: [sim.duration=3]
    run_name: "{case}_nominal_3s"
    axes:
      case: [cases/case1.yaml, cases/case2.yaml]
  - name: near_limit                       # issue 5: a design near the physical limit
    base: experiments/case1_nominal_near_limit.yaml
    run_name: "{case}_{scenario}_near_limit"
    axes:
      case: [cases/case1.yaml, cases/case2.yaml]
      scenario: [scenarios/nominal.yaml, scenarios/wrong_stiffness.yaml,
                 scenarios/offline_gp_small.yaml, scenarios/offline_gp_rich.yaml,
                 scenarios/online_gp.yaml]
  - name: hd                               # the harmonic-drive arm, both designs, 3 cases
    base: experiments/hd_base.yaml
    run_name: "hd_{case}_{scenario}{mpc}"
    axes:
      - mpc: {values: [mpc/report.yaml, mpc/near_limit.yaml], labels: ["", _near_limit]}
        sim.duration: {values: [3.0, 1.5], labels: ["", ""]}   # zipped with the design
      - case: [cases/case1.yaml, cases/case2.yaml, cases/case3.yaml]
      - scenario: {values: [scenarios/hd_prior.yaml, scenarios/hd_oracle.yaml,
                            scenarios/hd_offline_gp_small.yaml, scenarios/hd_offline_gp_rich.yaml,
                            scenarios/hd_online_gp_prior.yaml, scenarios/hd_online_gp_small.yaml],
                   labels: [prior, oracle, gp_small, gp_rich, online_prior, online_small]}

  - name: hd_sparse                        # issue 13: the rich residual GP as a subset-of-
    base: experiments/hd_base.yaml         # regressors GP on 30 of its 100 points (S1)
    set: [mpc=mpc/near_limit.yaml, mpc.design=near_limit, sim.duration=1.5,
          scenario=scenarios/hd_offline_gp_rich.yaml, scenario.predictor.sparse=30,
          scenario.name=hd_gp_rich_sor30]
    run_name: "hd_{case}_gp_rich_sor30_near_limit"
    axes:
      case: [cases/case1.yaml, cases/case2.yaml, cases/case3.yaml]

  - name: hd_uncertainty                   # issue 12: the GP's variance in the loop
    base: experiments/hd_limits.yaml       # near-limit design, a link limit above q_d on joint 1
    run_name: "hdu_{case}_{mpc_uncertainty}"
    axes:
      - case: [cases/case1.yaml, cases/case3.yaml]
        # between the oracle's overshoot and the 20-point GP's (case 1: 0.5 / 15.8 mrad above
        # q_d = pi/4; case 3: 4.0 / 22 mrad above q_d = 0)
        mpc.link_limits.upper: {values: [[0.7894, 3.1416], [0.008, 3.1416]], labels: ["", ""]}
      - scenario: [scenarios/hd_prior.yaml, scenarios/hd_offline_gp_small.yaml,
                   scenarios/hd_offline_gp_small.yaml, scenarios/hd_offline_gp_small.yaml,
                   scenarios/hd_oracle.yaml, scenarios/hd_online_gp_small.yaml,
                   scenarios/hd_online_gp_variance.yaml]
        mpc.uncertainty:
          values: [{mode: none}, {mode: none}, {mode: zero_order},
                   {mode: zero_order, probability: 0.9999, correlation: persistent},
                   {mode: none},
                   {mode: zero_order, probability: 0.9999, correlation: persistent},
                   {mode: zero_order, probability: 0.9999, correlation: persistent}]
          labels: [prior, mean, zo, zo_persistent, oracle, online_spread, online_variance]

  - name: baseline                         # the classical baseline: PD on the motor angle +
    base: experiments/case1_nominal.yaml   # gravity compensation (Tomei), theta_d from the
    set: [mpc.solver=pd, mpc.design=pd, sim.duration=3]   # predictor's law, same torque bound
    run_name: "{case}_{scenario}_pd"
    axes:
      case: [cases/case1.yaml, cases/case2.yaml]
      scenario: [scenarios/nominal.yaml, scenarios/wrong_stiffness.yaml,
                 scenarios/offline_gp_rich.yaml]
  - name: hd_baseline                      # the same on the harmonic-drive arm
    base: experiments/hd_base.yaml
    set: [mpc.solver=pd, mpc.design=pd, sim.duration=3]
    run_name: "hd_{case}_{scenario}_pd"
    axes:
      case: [cases/case1.yaml, cases/case2.yaml, cases/case3.yaml]
      scenario: {values: [scenarios/hd_prior.yaml, scenarios/hd_oracle.yaml,
                          scenarios/hd_offline_gp_rich.yaml],
                 labels: [prior, oracle, gp_rich]}

  - name: tracking                         # issue 15: 4 references x 2 NMPC designs + PD
    base: experiments/case1_nominal.yaml   # from the exact state (12 runs)
    run_name: "trk_{case}_{mpc}"
    axes:
      - case: [cases/track_circle_slow.yaml, cases/track_circle_fast.yaml,
               cases/track_rest_to_rest.yaml, cases/track_chirp.yaml]
        sim.duration: {values: [4.5, 2.5, 1.5, 4.2], labels: ["", "", "", ""]}
      - mpc: {values: [mpc/report.yaml, mpc/near_limit.yaml, mpc/report.yaml],
              labels: [report, near_limit, pd]}
        mpc.solver: {values: [rti, rti, pd], labels: ["", "", ""]}
        mpc.design: {values: [report, near_limit, pd], labels: ["", "", ""]}
  - name: tracking_encoders                # the fast circle and the chirp with 17-bit
    base: experiments/case1_nominal.yaml   # encoders + EKF (6 runs)
    set: ["sim.sensors={counts_per_rev: 131072}"]
    run_name: "trk_{case}_{mpc}_enc17"
    axes:
      - case: [cases/track_circle_fast.yaml, cases/track_chirp.yaml]
        sim.duration: {values: [2.5, 4.2], labels: ["", ""]}
      - mpc: {values: [mpc/report.yaml, mpc/near_limit.yaml, mpc/report.yaml],
              labels: [report, near_limit, pd]}
        mpc.solver: {values: [rti, rti, pd], labels: ["", "", ""]}
        mpc.design: {values: [report, near_limit, pd], labels: ["", "", ""]}
  - name: hd_tracking                      # the harmonic-drive arm: its rated prior against
    base: experiments/hd_base.yaml         # the residual GP and the true law (12 runs)
    run_name: "hdtrk_{case}_{scenario}_{mpc}"
    axes:
      - case: [cases/track_circle_fast.yaml, cases/track_rest_to_rest.yaml]
        sim.duration: {values: [2.5, 1.5], labels: ["", ""]}
      - mpc: {values: [mpc/near_limit.yaml, mpc/report.yaml], labels: [near_limit, pd]}
        mpc.solver: {values: [rti, pd], labels: ["", ""]}
        mpc.design: {values: [near_limit, pd], labels: ["", ""]}
      - scenario: {values: [scenarios/hd_prior.yaml, scenarios/hd_offline_gp_rich.yaml,
                            scenarios/hd_oracle.yaml],
                   labels: [prior, gp_rich, oracle]}
  - name: encoders                         # T2: regulation with 17-bit encoders + estimator
    base: experiments/case1_nominal.yaml   # against the exact state, same run (12 runs; the
    run_name: "{case}_{scenario_name}_{mpc}"   # report's design is not at rest in 3 s)
    axes:
      - case: [cases/case1.yaml, cases/case2.yaml]
      - mpc: {values: [mpc/near_limit.yaml, mpc/report.yaml], labels: [near_limit, pd]}
        mpc.solver: {values: [rti, pd], labels: ["", ""]}
        mpc.design: {values: [near_limit, pd], labels: ["", ""]}
        sim.duration: {values: [1.5, 3.0], labels: ["", ""]}
      - scenario.name: {values: [exact_state, encoders, encoders_diff],
                        labels: [exact_state, encoders, encoders_diff]}
        sim.sensors: {values: [null, {counts_per_rev: 131072},
                               {counts_per_rev: 131072, estimator: {kind: difference}}],
                      labels: ["", "", ""]}

  - name: hd_online_encoders               # online learning under 17-bit encoders: labels from
    base: experiments/hd_base.yaml         # the EKF's positions over 2 x 10 samples (4 runs)
    set: [mpc=mpc/near_limit.yaml, mpc.design=near_limit, sim.duration=1.5,
          scenario=scenarios/hd_online_gp_prior.yaml]
    run_name: "hd_{case}_{scenario_name}_near_limit"
    axes:
      - case: [cases/case1.yaml, cases/case3.yaml]
      - scenario.name: {values: [online_exact_state, online_encoders],
                        labels: [online_exact_state, online_encoders]}
        sim.sensors: {values: [null, {counts_per_rev: 131072}], labels: ["", ""]}
        scenario.online.label_window: {values: [null, 10], labels: ["", ""]}

sweeps:                                    # each into <results>/sweeps/<name>
  - sweeps/stiffness.yaml                  # settling against the stiffness error (44 runs)
  - sweeps/hd_data_size.yaml               # L5: training-set size x 5 seeds (25 runs)

experiments:                               # single runs, by file
  - experiments/3r_nominal.yaml            # the same MPC file on a 3R arm

limits:                                    # minimum time / minimum settling per case
  - {config: experiments/case1_nominal.yaml}
  - {config: experiments/case1_nominal.yaml, set: [case=cases/case2.yaml]}

report: {out: report}
