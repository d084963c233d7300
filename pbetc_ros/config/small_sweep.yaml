# A small multi-axis sweep: 72 cells of 200 s, 5-12 s on this 2-core machine (depending on its load).
#   pbetc sweep pbetc_ros/config/small_sweep.yaml --out small-sweep --plot small-sweep/plots
# B and eta are designed per cell (null), since kappa moves the bound (Bs) and b (aaaae).
# kappa = 2 admits no B at all (Bs), and PETC at kappa = 20 has tau < h (hjgfs): those cells are
# recorded as invalid with the named condition. u0_sample: two random smooth initial profiles
# (drawn from seed 0) with the paper profile's norm.
name: small
base: paper_example.yaml
horizon: 200
seed: 0
set: {trigger.B: null, trigger.eta: null}
axes:
  trigger.strategy: [p-cetc, p-petc]
  trigger.c: {start: 0.001, stop: 100, num: 6, log: true}
  trigger.kappa: [2, 5, 20]
  u0_sample: {count: 2}
outputs: {convergence_fraction: 0.01}
