"""Numbers reported in the paper (Dalla Libera et al.), for side-by-side tables."""

#: nMSE [%] per joint on the test set, PyBullet iiwa (paper Fig. 2 table).
PAPER_NMSE = {
    "se": (3.99, 0.48, 4.22, 0.88, 7.95, 10.86, 4.91),
    "gip": (0.42, 0.12, 0.55, 0.18, 1.21, 1.80, 1.05),
}

#: The paper's qualitative tracking findings (Section V-B, V-C), keyed by (experiment, controller).
PAPER_TRACKING = {
    ("no_error", "GP-FL", "se"): "works at first, fails late in the horizon (near-zero torques)",
    ("no_error", "GP-FL-DCE", "se"): "tracks",
    ("no_error", "GP-FL", "gip"): "tracks",
    ("no_error", "GP-FL-DCE", "gip"): "identical to GP-FL with GIP",
    ("initial_error", "GP-FL", "se"): "fails from the start (zero torques)",
    ("initial_error", "GP-FL-DCE", "se"): "converges like the exact model; steady-state |e| < 1°, larger than GIP",
    ("initial_error", "GP-FL", "gip"): "converges like the exact model; steady-state |e| < 1°",
    ("initial_error", "GP-FL-DCE", "gip"): "identical to GP-FL with GIP",
}
