"""The numbers the paper reports (its Tables I-IV), shown beside ours. Reference values, not results."""

# Table I: influenceable human, 1000 trials: collision %, completion %, completion time mean, std (s)
TABLE1 = {
    "nosafety": (28.5, 71.5, 3.5, 1.8),
    "ssa-paper": (19.1, 52.3, 8.9, 4.7),  # the paper's SSA is the naive one (ssa-paper); ours, "ssa", is tuned
    "robust-ra": (1.4, 97.0, 2.6, 2.1),
    "marginal-ra": (1.5, 98.0, 2.5, 1.3),
    "slide": (1.9, 98.1, 1.9, 0.8),
}

# Table II: ADE (FDE) in metres, on all / interactive / non-interactive points
TABLE2 = {
    "marginal": {"all": (0.002, 0.12), "interactive": (0.007, 0.40), "non_interactive": (0.001, 0.07)},
    "cbp": {"all": (0.001, 0.09), "interactive": (0.007, 0.30), "non_interactive": (0.0007, 0.04)},
}
TABLE2_POINTS = {"all": 14000, "interactive": 2457, "non_interactive": 11543}

# Table III: mean inferred human control bound size per joint (N·m; the full range is 20)
TABLE3 = {
    "marginal": {"all": (12.3, 12.7), "interactive": (13.8, 13.6), "non_interactive": (11.9, 12.5)},
    "cbp": {"all": (7.8, 8.3), "interactive": (12.7, 12.9), "non_interactive": (6.7, 7.3)},
}

# Table IV: SLIDE against in- and out-of-distribution humans
TABLE4 = {
    "influenceable": (1.9, 98.1, 1.9, 0.8),
    "stubborn": (1.8, 98.1, 2.0, 0.9),
    "adversarial": (3.8, 96.2, 1.9, 0.7),
}
