# The whole study of the report, run by `make reproduce-all` (flexjoint reproduce).
# Paths are relative to this file; outputs land under `results`.
results: ../results
experiments:
  - experiments/case1_nominal.yaml
  - experiments/case2_nominal.yaml
  - experiments/case1_wrong_stiffness.yaml
  - experiments/case2_wrong_stiffness.yaml
report: {out: report}
