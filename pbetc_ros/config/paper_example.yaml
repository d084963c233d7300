# The paper's Section 4 example (ROS 2 parameter-file form).
# The same file configures `pbetc design|simulate|table` and the ROS nodes.
# B and eta are the paper's printed (rounded) values: they miss (Bs) and (qptya)
# by about 0.1%, which pbetc reports as a warning. Omit them to have pbetc design them.
/**:
  ros__parameters:
    plant:   {eps: 0.1, lambda: "0.25", q: 2.0, theta1: 1, theta2: 0, u0: "10*x**2*(x-1)**2", nodes: 201, dt: 0.001}
    trigger: {strategy: p-cetc, c: 1.0, gamma: 1.0, sigma: 0.9, kappa: 5.0, B: 3308.7, eta: 0.0383, m0: 1.0e-4, h: 0.01}
