# Settling time and final error against the predictor's stiffness error: k1 and k2 of the
# predictor both scaled by a factor 0.5 .. 1.5 (11 values; 1.0 is the true law), for both
# designs and both cases of the report (44 closed loops). flexjoint sweep configs/sweeps/stiffness.yaml
name: stiffness
base: ../experiments/case1_nominal.yaml
set: [scenario=../scenarios/wrong_stiffness.yaml]
run_name: "stiffness_{case}{mpc}_k{scenario_predictor_k1}"
axes:
  - mpc: {values: [../mpc/report.yaml, ../mpc/near_limit.yaml], labels: ["", _near_limit]}
    sim.duration: {values: [3.0, 1.5], labels: ["", ""]}       # long enough to settle
  - case: [../cases/case1.yaml, ../cases/case2.yaml]
  - scenario.predictor.k1: {linspace: [500, 1500, 11]}       # [Nm/rad] factor x 1000
    scenario.predictor.k2: {linspace: [50, 150, 11]}         # zipped: the same factor on k2
