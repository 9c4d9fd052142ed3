# What an engineer without data would use: the rated linear stiffness of the harmonic drive.
name: hd_prior
predictor:
  law: cubic
  k1: 1000.0         # [Nm/rad] the catalogue's rated stiffness K3
  k2: 0.0
