# Rich dataset (report sec. 6.3, fig. 11): 100 points including exciting trajectories and
# "extreme configurations" (large |q - theta|). Same seed and test set as collect_small.
name: collect_hardening_rich
robot:                    # the Table 1 arm with strongly hardening joints
  n_links: 2
  elastic: {law: hardening, k1: 1000.0, k2: 1.5e+5}
collect:
  seed: 0
  dt: 1.0e-3
  plant_integrator: euler
  sampling: spread
  open_loop:
    n_points: 20
    n_trajectories: 2
    duration: 1.0
    amplitude: 0.5
    f_max: 1.0
  exciting:
    n_points: 40
    n_trajectories: 2
    duration: 1.0
    amplitude: 60.0       # Nm, bound on |tau - g(q0)|
    f_min: 0.5
    f_max: 5.0
  extreme:
    n_points: 40
    n_trajectories: 2
    duration: 0.5
    amplitude: 100.0      # Nm pulses: deflections up to about 0.25 rad
    pulse_min: 0.02
    pulse_max: 0.1
  test:
    n_trajectories: 2
    duration: 1.0
    stride: 5
    amplitude: 50.0
