# Small dataset (report sec. 6.3, fig. 10): open-loop torques only, 20 points.
robot: ../robot/2r_harmonic_drive.yaml   # the harmonic-drive arm
name: collect_hd_small
collect:
  seed: 0
  dt: 1.0e-3              # Ts [s], Euler plant as in the report
  plant_integrator: euler
  sampling: spread        # evenly in time over the source's trajectories
  open_loop:
    n_points: 20
    n_trajectories: 2
    duration: 1.0         # s per trajectory
    amplitude: 0.5        # rad, bound on |q_ref - q0|
    f_max: 1.0            # Hz
  test:                   # held-out exciting trajectories (evaluation, figs. 5-6)
    n_trajectories: 2
    duration: 1.0
    stride: 5
    amplitude: 50.0       # Nm
