# As hd_online_gp_small, but each retrain takes the candidates of largest posterior variance
# (greedy, each pick added to the GP's inputs before the next) instead of spreading them in time.
name: hd_online_gp_variance
predictor:
  law: gp
  prior: {law: cubic, k1: 1000.0, k2: 0.0}
  model: ../../results/models/hd_small.h5
online:
  enabled: true
  retrains: 10
  points_per_retrain: 10
  start: 0.05
  period: 0.08
  selection: variance
  max_points: 120
