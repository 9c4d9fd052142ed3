name: case1_online_gp_near_limit
robot: ../robot/2r_table1.yaml
mpc: ../mpc/near_limit.yaml
case: ../cases/case1.yaml
scenario: ../scenarios/online_gp.yaml
sim:
  duration: 1.5          # [s] long enough to show the settling (horizon 0.3 s)
  dt: 0.001              # [s] Ts, control period and plant step (Table 2)
  plant_integrator: euler  # the report's setting; rk4 with substeps for a finer plant
  plant_substeps: 1
  seed: 0
  settle_tol: 0.001      # [rad] band for the settling time
