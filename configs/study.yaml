# The whole study of the report, run by `make reproduce-all` (flexjoint reproduce).
# Paths are relative to this file; outputs land under `results`.
results: ../results

collect:                                   # sec. 4: datasets from the true plant
  - {config: learning/collect_small.yaml, out: data/small.h5}   # 20 open-loop points
  - {config: learning/collect_rich.yaml, out: data/rich.h5}     # 100 incl. exciting/extreme

train:                                     # sec. 4.3: GP vs NN, stored as data
  - {config: learning/train.yaml, data: data/small.h5, out: models/small.h5}
  - {config: learning/train.yaml, data: data/rich.h5, out: models/rich.h5}

experiments:                               # sec. 6: 5 scenarios x 2 cases, report design
  - experiments/case1_nominal.yaml
  - experiments/case2_nominal.yaml
  - experiments/case1_wrong_stiffness.yaml
  - experiments/case2_wrong_stiffness.yaml
  - experiments/case1_offline_gp_small.yaml
  - experiments/case2_offline_gp_small.yaml
  - experiments/case1_offline_gp_rich.yaml
  - experiments/case2_offline_gp_rich.yaml
  - experiments/case1_online_gp.yaml
  - experiments/case2_online_gp.yaml
  - experiments/case1_nominal_3s.yaml      # the report's design, run until it settles
  - experiments/case2_nominal_3s.yaml
  - experiments/case1_nominal_near_limit.yaml          # issue 5: a design near the limit
  - experiments/case2_nominal_near_limit.yaml
  - experiments/case1_wrong_stiffness_near_limit.yaml
  - experiments/case2_wrong_stiffness_near_limit.yaml
  - experiments/case1_offline_gp_small_near_limit.yaml
  - experiments/case2_offline_gp_small_near_limit.yaml
  - experiments/case1_offline_gp_rich_near_limit.yaml
  - experiments/case2_offline_gp_rich_near_limit.yaml
  - experiments/case1_online_gp_near_limit.yaml
  - experiments/case2_online_gp_near_limit.yaml
  - experiments/3r_nominal.yaml            # the same MPC file on a 3R arm

limits:                                    # minimum time / minimum settling per case
  - {config: experiments/case1_nominal.yaml}
  - {config: experiments/case2_nominal.yaml}

report: {out: report}
