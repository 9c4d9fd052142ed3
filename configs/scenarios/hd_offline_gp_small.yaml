# The rated linear prior plus a GP of its residual, trained offline on 20 open-loop points of
# the harmonic-drive arm (configs/learning/collect_hd_small.yaml, train_hd.yaml).
name: hd_offline_gp_small
predictor:
  law: gp
  prior: {law: cubic, k1: 1000.0, k2: 0.0}
  model: ../../results/models/hd_small.h5
