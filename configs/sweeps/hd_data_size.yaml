# Final error and settling time against the size of the residual GP's training set on the
# harmonic-drive arm (issue "learning where it matters", L5): 5 .. 100 points of the rich
# dataset, 5 random subsets each, the near-limit design, case 3 (both joints loaded). The
# hyperparameters are those of the 100-point fit; 100 slots for every size, so the 25 runs
# share one compiled solver. flexjoint sweep configs/sweeps/hd_data_size.yaml
name: hd_data_size
base: ../experiments/hd_base.yaml
set: [mpc=../mpc/near_limit.yaml, sim.duration=1.5, case=../cases/case3.yaml,
      scenario=../scenarios/hd_offline_gp_rich.yaml, scenario.predictor.max_points=100]
run_name: "hd_size_n{scenario_predictor_n_points}_s{scenario_predictor_subset_seed}"
axes:
  scenario.predictor.n_points: [5, 10, 20, 50, 100]
  scenario.predictor.subset_seed: {seeds: 5}
