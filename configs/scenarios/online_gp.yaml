# Sec. 6.4, fig. 12: start from the GP on the small dataset and refine it while the robot
# moves: 10 retrains adding 10 points each. The GP data enter the solver as parameters of
# max_points slots, so a retrain changes numbers, not the solver.
name: online_gp
predictor:
  law: gp
  model: ../../results/models/small.h5
online:
  enabled: true
  retrains: 10
  points_per_retrain: 10
  start: 0.05                     # [s] first retrain
  period: 0.08                    # [s] between retrains (last at 0.77 s)
  selection: spread               # candidates since the last retrain, spread in time
  optimize_hyperparameters: false # fast refit (Cholesky), hyperparameters of the offline GP
  max_points: 120                 # 20 initial + 10 x 10
