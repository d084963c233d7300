# Table 1 of the paper as a sweep: `pbetc sweep pbetc_ros/config/table1_sweep.yaml --out table1-sweep`
# gives the same updates and dwell times per cell as `pbetc table` (same engine, same horizon).
# family uses the Table 1 convention: c = 0 is the regular trigger, c > 0 the performance-barrier one (Remark 5).
name: table1
base: paper_example.yaml
horizon: 500
engine: blocks               # the default of `pbetc table` and `pbetc simulate`
axes:
  family: [cetc, petc, stc]
  trigger.c: [0, 0.001, 0.01, 0.1, 1, 10, 100]
