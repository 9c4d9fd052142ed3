# Sec. 6.3, fig. 10: the predictor's elastic term is a GP trained offline on a small dataset
# (20 open-loop points; flexjoint collect configs/learning/collect_small.yaml).
name: offline_gp_small
predictor:
  law: gp
  model: ../../results/models/small.h5   # relative to the experiment file
