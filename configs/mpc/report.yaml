# The report's NMPC (sec. 3, 5, Table 2). The report gives no alpha values: ours are below.
solver: rti              # rti: one Gauss-Newton QP per step (fast); ipopt: converged reference
horizon: 30              # p, prediction steps of Ts = 1 ms
integrator: euler        # eq. 39
u_max: 100.0             # [Nm] bound on tau_MPC (eq. 20)
bound_on: mpc
gravity_compensation: true   # tau = tau_MPC + g(q_d) (eqs. 27-29)
weights:
  theta: 1000.0          # alpha1, |theta_d - theta|^2   [1/rad^2]
  thetadot: 1.0          # alpha2, |thetadot|^2          [s^2/rad^2]
  smooth: 0.001          # alpha3, |u_i - u_{i-1}|^2     [1/Nm^2]
  link: 0.0              # not in the report
  linkdot: 0.0
lqr:                     # terminal cost from the discrete Riccati equation (eq. 25)
  enabled: true
  Q: {q: 10, theta: 1, qdot: 0, thetadot: 0}   # Table 2 per state block (any n links)
  R: 1                                          # per joint
terminal_box:            # |theta - theta_d| <= eps on the last K steps (eq. 23)
  steps: 5
  eps: 0.05              # [rad]
  mode: soft             # soft: slack with L1 + L2 penalty (always feasible); hard: as written
  penalty_l1: 10000.0
  penalty_l2: 10000.0
ipopt: {tol: 1.0e-8, max_iter: 200, hessian: exact}
hessian_refresh: 10      # rti: new QP Hessian / box Jacobian every 10 steps, exact gradient every step
qp_solver: daqp          # DAQP; its working set is kept from the previous step
