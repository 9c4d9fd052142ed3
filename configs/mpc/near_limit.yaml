# A second NMPC design, near the physical limit (issue 5), beside the report's (report.yaml).
# Measured (scripts/tune_near_limit.py, Euler plant at 1 ms): settling to 1e-3 rad in 0.501 s
# (case 1) and 1.041 s (case 2), 1.19x and 1.15x the minimum settling time (0.422 / 0.909 s).
# What matters: a cost on the link (the regulated output), a link-velocity weight of about
# 5e-4 s^2 times the link weight (less overshoots at the arrival, more creeps), a nearly free
# input (smoothing 1e-5) and a prediction grid coarser than the control period. Scaling all
# weights, the horizon (20..50 intervals), the terminal cost and a soft box change < 1 ms.
design: near_limit       # label of this design in reports
solver: rti
horizon: 30              # N prediction intervals ...
dt_pred: 0.01            # [s] ... of 10 ms (0.3 s ahead); control still applied every sim.dt
integrator: rk4          # one RK4 step per prediction interval
u_max: 100.0             # [Nm] bound on tau_MPC, as in the report (eq. 20)
bound_on: mpc
gravity_compensation: true
weights:
  theta: 0.0             # no motor-angle cost: the link is what must settle
  thetadot: 0.0          # a motor-velocity weight only slows the move
  smooth: 1.0e-5         # |u_i - u_{i-1}|^2 [1/Nm^2]: a small regulariser of the input
  link: 1.0e+6           # |q - q_d|^2       [1/rad^2]
  linkdot: 500.0         # |qdot|^2          [s^2/rad^2]
lqr:                     # terminal cost: the LQR cost-to-go of the same link weights
  enabled: true          # (S, K on the prediction model's own 10 ms RK4 discretisation)
  Q: {q: 1.0e+6, theta: 0, qdot: 500, thetadot: 0}   # per state block (any n links)
  R: 1.0e-4                                         # per joint
terminal_box:
  steps: 0               # no box: the report's box is on theta, and the link is regulated
  eps: 0.05
  mode: soft
  penalty_l1: 10000.0
  penalty_l2: 10000.0
ipopt: {tol: 1.0e-8, max_iter: 200, hessian: exact}
qp_solver: daqp
