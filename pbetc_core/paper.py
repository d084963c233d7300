"""Reference values printed in the paper, for side-by-side comparison only (never outputs)."""

TABLE1_C = (0.0, 0.001, 0.01, 0.1, 1.0, 10.0, 100.0)
TABLE1_HORIZON_S = 500.0
TABLE1_PAPER_AVG_DWELL_S = {  # Table 1 (hjklpi), average dwell times in seconds
    "cetc": (0.6104, 6.8585, 9.596, 11.9984, 10.3245, 10.3261, 10.3422),
    "petc": (0.6178, 7.077, 9.7182, 12.391, 10.3325, 10.3258, 10.3387),
    "stc": (0.1037, 0.1433, 0.2369, 0.4269, 0.3682, 0.1366, 0.05),
}
DERIVED_PAPER = {  # Section 4
    "alpha1": 0.3466, "alpha2": 0.5405, "beta1": 3.4665, "beta2": 5.4055, "rho": 827.1872,
    "tau": 0.01, "eta": 0.0383,
}
FIGURE_C = {"cetc": 1.0, "petc": 1.0, "stc": 0.01}  # c used for Figs. of Section 4
