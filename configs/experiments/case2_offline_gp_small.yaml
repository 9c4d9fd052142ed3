name: case2_offline_gp_small
robot: ../robot/2r_table1.yaml
mpc: ../mpc/report.yaml
case: ../cases/case2.yaml
scenario: ../scenarios/offline_gp_small.yaml
sim:
  duration: 1.0          # [s] T, time to perform the task (Table 2)
  dt: 0.001              # [s] Ts, control period and plant step (Table 2)
  plant_integrator: euler  # the report's setting; rk4 with substeps for a finer plant
  plant_substeps: 1
  seed: 0
  settle_tol: 0.001      # [rad] band for the settling time
