# The report's NMPC on a 3R arm: the same MPC file serves any number of links (weights per
# state block, broadcast per joint).
name: 3r_nominal
robot: ../robot/3r.yaml
mpc: ../mpc/report.yaml
case: ../cases/3r_case1.yaml
scenario: ../scenarios/nominal.yaml
sim:
  duration: 1.0          # [s]
  dt: 0.001              # [s]
  plant_integrator: euler
  plant_substeps: 1
  seed: 0
  settle_tol: 0.001      # [rad]
