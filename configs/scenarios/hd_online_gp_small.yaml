# Online learning from the 20-point residual GP: 10 retrains of 10 points.
name: hd_online_gp_small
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
  selection: spread
  max_points: 120
