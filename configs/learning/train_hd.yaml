# GP vs shallow NN on the same data (report sec. 4.3, figs. 5-6).
name: train_hd
train:
  structure: full           # primary models: psi(z) in R^n from z in R^n (the report)
  compare_structures: true  # also fit per_joint: psi_i(z_i)
  sizes: [10, 20, 50, 100]  # learning curve (sizes above the dataset's are skipped)
  seed: 0
  max_points: 200           # largest training set accepted (stored GP: one slot per point)
  gp:
    kernel: rbf
    ard: true
    lengthscale: 0.1
    lengthscale_bounds: [1.0e-3, 1.0e3]
    signal_variance: 1.0
    signal_variance_bounds: [1.0e-3, 1.0e4]
    noise: 1.0e-4
    noise_bounds: [1.0e-6, 1.0]   # normalised units; the floor keeps duplicates fittable
    n_restarts: 2
    normalize_y: true
  nn:
    hidden: 10
    activation: tanh
    solver: lbfgs
    max_iter: 5000
    alpha: 1.0e-4
  prior:                    # the GP and the NN learn the residual of the rated linear law
    law: cubic
    k1: 1000.0
    k2: 0.0
