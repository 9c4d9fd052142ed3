# A small sweep (about a minute on 2 cores): settling against the stiffness error of the
# predictor, case 1, the near-limit design. flexjoint sweep configs/sweeps/quick.yaml
name: quick
base: ../experiments/case1_nominal_near_limit.yaml
set: [scenario=../scenarios/wrong_stiffness.yaml, sim.duration=1.0]
run_name: "quick_k{scenario_predictor_k1}"
axes:
  - scenario.predictor.k1: {linspace: [700, 1300, 5]}     # [Nm/rad] 0.7 .. 1.3 x the true 1000
    scenario.predictor.k2: {linspace: [70, 130, 5]}       # zipped: the same factor on k2
