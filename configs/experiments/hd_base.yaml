# The harmonic-drive study (report design): a base that matrices vary (configs/study.yaml).
# 3 s: the report's design settles slowly even with the oracle.
name: hd_base
robot: ../robot/2r_harmonic_drive.yaml
mpc: ../mpc/report.yaml
case: ../cases/case1.yaml
scenario: ../scenarios/hd_prior.yaml
sim:
  duration: 3.0
  dt: 0.001
  plant_integrator: euler
  plant_substeps: 1
  seed: 0
  settle_tol: 0.001
