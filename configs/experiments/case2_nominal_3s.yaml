name: case2_nominal_3s
robot: ../robot/2r_table1.yaml
mpc: ../mpc/report.yaml
case: ../cases/case2.yaml
scenario: ../scenarios/nominal.yaml
sim:
  duration: 3.0          # [s] longer than the report's T = 1 s, to measure settling
  dt: 0.001              # [s] Ts, control period and plant step (Table 2)
  plant_integrator: euler  # the report's setting; rk4 with substeps for a finer plant
  plant_substeps: 1
  seed: 0
  settle_tol: 0.001      # [rad] band for the settling time
