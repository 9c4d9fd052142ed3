# Uncertainty-aware GP-MPC (the hd_uncertainty matrix of configs/study.yaml): the harmonic-drive
# arm, the near-limit design with a link limit just above q_d on joint 1, placed between the
# overshoot of the oracle and that of the mean-only 20-point GP (measured in the hd study,
# case 1: oracle 0.5 mrad, prior 7.5 mrad, prior + GP 20 points 15.8 mrad).
name: hd_limits
robot: ../robot/2r_harmonic_drive.yaml
mpc: ../mpc/near_limit.yaml
case: ../cases/case1.yaml
scenario: ../scenarios/hd_offline_gp_small.yaml
sim:
  duration: 1.5
  dt: 0.001
  plant_integrator: euler
  plant_substeps: 1
  seed: 0
  settle_tol: 0.001
