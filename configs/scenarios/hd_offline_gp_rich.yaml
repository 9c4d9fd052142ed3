# The rated linear prior plus a GP of its residual on 100 points (exciting and extreme motions
# included: every segment of the law is reached).
name: hd_offline_gp_rich
predictor:
  law: gp
  prior: {law: cubic, k1: 1000.0, k2: 0.0}
  model: ../../results/models/hd_rich.h5
