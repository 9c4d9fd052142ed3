# Sec. 6.3, fig. 11: GP trained offline on the rich dataset (100 points with exciting
# trajectories and extreme configurations; configs/learning/collect_rich.yaml).
name: offline_gp_rich
predictor:
  law: gp
  model: ../../results/models/rich.h5
