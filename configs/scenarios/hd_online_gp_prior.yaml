# Online learning from the prior alone: no data at the start (n_points 0; the GP's
# hyperparameters come from the offline fit of the small model, its data do not), 10 retrains
# of 10 points while the robot moves.
name: hd_online_gp_prior
predictor:
  law: gp
  prior: {law: cubic, k1: 1000.0, k2: 0.0}
  model: ../../results/models/hd_small.h5
  n_points: 0
online:
  enabled: true
  retrains: 10
  points_per_retrain: 10
  start: 0.05
  period: 0.08
  selection: spread
  max_points: 100
