"""Values published in the thesis, transcribed for `report --paper`.

Free Fall rows of Tables 3.5-3.8 (newtons), columns in the order of `sim.metrics.METRICS`. Tables
3.9-3.12 repeat the same free-fall rows for the mixed policy. Here in core/ since both the
calibration (`calibrate.py`) and the report compare against these values.

`CH3_TABLES` holds every cell of Tables 3.5-3.12 (section 3.3): per row the five values in newtons as
printed (three significant figures) and the printed reductions P in percent (eq. 3.11; None for the
Free Fall row). The thesis computed P from unrounded values, so recomputing it from the printed
values differs by up to about 1.3 points; `tests/test_thesis_values.py` checks every cell against the
thesis text and that difference against the rounding bound.
"""

from __future__ import annotations

FREE_FALL = {
    "along": (8.04e3, 8.04e3, 5.95e3, 7.26e3, 7.64e3),  # Table 3.5
    "left_bent": (5.29e3, 5.29e3, 4.05e3, 4.92e3, 5.25e3),  # Table 3.6
    "right_bent": (4.55e3, 4.55e3, 2.37e3, 3.79e3, 4.49e3),  # Table 3.7
    "both_bent": (7.98e3, 7.98e3, 4.66e3, 5.22e3, 6.93e3),  # Table 3.8
}
FREE_FALL_TABLES = {"along": "3.5", "left_bent": "3.6", "right_bent": "3.7", "both_bent": "3.8"}

CH3_ROWS = ("Free Fall", "Baseline", "Momentum-Based", "Mean-Based", "Dense", "Policy 25 Hz", "Policy 12.5 Hz")
"""Row labels of Tables 3.5-3.12, in the thesis' order."""

# Tables 3.5-3.12, transcribed by hand from section 3.3; columns in the order of `sim.metrics.METRICS`.
CH3_TABLES: dict[str, dict] = {
    "3.5": {
        "train": "along",
        "test": "along",
        "rows": {
            "Free Fall": {"values": (8.04e3, 8.04e3, 5.95e3, 7.26e3, 7.64e3), "reductions": None},
            "Baseline": {
                "values": (5.62e3, 5.62e3, 1.84e3, 3.40e3, 3.13e3),
                "reductions": (30.06, 30.06, 69.01, 53.19, 58.99),
            },
            "Momentum-Based": {
                "values": (4.42e3, 4.42e3, 2.42e3, 3.48e3, 3.59e3),
                "reductions": (45.06, 45.06, 59.34, 52.01, 52.98),
            },
            "Mean-Based": {
                "values": (1.02e4, 1.02e4, 2.09e3, 5.33e3, 5.63e3),
                "reductions": (-27.25, -27.25, 64.93, 26.64, 26.38),
            },
            "Dense": {
                "values": (1.43e4, 1.43e4, 1.63e3, 4.89e3, 7.87e3),
                "reductions": (-78.11, -78.11, 72.55, 32.61, -3.05),
            },
            "Policy 25 Hz": {
                "values": (3.19e3, 3.19e3, 4.66e2, 2.10e3, 3.09e3),
                "reductions": (60.36, 60.36, 92.16, 71.09, 59.59),
            },
            "Policy 12.5 Hz": {
                "values": (2.53e3, 2.53e3, 1.05e3, 1.87e3, 1.67e3),
                "reductions": (68.58, 68.58, 82.36, 74.25, 78.19),
            },
        },
    },
    "3.6": {
        "train": "left_bent",
        "test": "left_bent",
        "rows": {
            "Free Fall": {"values": (5.29e3, 5.29e3, 4.05e3, 4.92e3, 5.25e3), "reductions": None},
            "Baseline": {
                "values": (8.82e3, 8.82e3, 2.62e3, 5.52e3, 6.63e3),
                "reductions": (-66.79, -66.79, 35.32, -12.2, -26.16),
            },
            "Momentum-Based": {
                "values": (7.77e3, 7.77e3, 2.66e3, 5.73e3, 7.55e3),
                "reductions": (-46.93, -46.93, 34.25, -16.52, -43.8),
            },
            "Mean-Based": {
                "values": (1.10e4, 1.10e4, 4.95e2, 5.36e3, 1.04e4),
                "reductions": (-107.89, -107.89, 87.77, -8.89, -98.82),
            },
            "Dense": {
                "values": (5.36e3, 5.36e3, 1.69e3, 2.97e3, 3.68e3),
                "reductions": (-1.31, -1.31, 58.37, 39.55, 29.94),
            },
            "Policy 25 Hz": {
                "values": (5.37e3, 5.37e3, 4.03e3, 4.71e3, 5.36e3),
                "reductions": (-1.62, -1.62, 0.59, 4.25, -2.1),
            },
            "Policy 12.5 Hz": {
                "values": (3.93e3, 3.93e3, 1.77e3, 2.21e3, 2.95e3),
                "reductions": (25.75, 25.75, 56.31, 55.07, 43.85),
            },
        },
    },
    "3.7": {
        "train": "right_bent",
        "test": "right_bent",
        "rows": {
            "Free Fall": {"values": (4.55e3, 4.55e3, 2.37e3, 3.79e3, 4.49e3), "reductions": None},
            "Baseline": {
                "values": (4.50e3, 4.50e3, 7.19e2, 2.64e3, 3.81e3),
                "reductions": (1.17, 1.17, 69.68, 30.22, 15.06),
            },
            "Momentum-Based": {
                "values": (5.90e3, 5.90e3, 1.82e3, 3.49e3, 5.59e3),
                "reductions": (-29.69, -29.69, 23.13, 7.91, -24.42),
            },
            "Mean-Based": {
                "values": (7.59e3, 7.59e3, 1.30e3, 3.17e3, 4.64e3),
                "reductions": (-66.93, -66.93, 45.34, 16.33, -3.45),
            },
            "Dense": {
                "values": (2.47e3, 2.47e3, 8.40e2, 1.54e3, 1.94e3),
                "reductions": (45.81, 45.81, 64.55, 59.36, 56.76),
            },
            "Policy 25 Hz": {
                "values": (4.00e3, 4.00e3, 1.29e3, 2.40e3, 2.89e3),
                "reductions": (12.11, 12.11, 45.58, 36.6, 35.63),
            },
            "Policy 12.5 Hz": {
                "values": (1.70e3, 1.70e3, 1.01e3, 1.26e3, 1.21e3),
                "reductions": (62.52, 62.52, 57.54, 66.83, 72.97),
            },
        },
    },
    "3.8": {
        "train": "both_bent",
        "test": "both_bent",
        "rows": {
            "Free Fall": {"values": (7.98e3, 7.98e3, 4.66e3, 5.22e3, 6.93e3), "reductions": None},
            "Baseline": {
                "values": (6.76e3, 6.76e3, 4.55e3, 5.04e3, 6.61e3),
                "reductions": (15.3, 15.3, 2.39, 3.57, 4.63),
            },
            "Momentum-Based": {
                "values": (1.35e4, 1.35e4, 7.46e2, 8.72e3, 1.32e4),
                "reductions": (-69.46, -69.46, 83.98, -66.99, -90.1),
            },
            "Mean-Based": {
                "values": (1.86e4, 1.86e4, 5.25e3, 1.45e4, 1.83e4),
                "reductions": (-132.74, -132.74, -12.68, -177.86, -164.13),
            },
            "Dense": {
                "values": (1.27e4, 1.27e4, 1.73e3, 4.79e3, 1.06e4),
                "reductions": (-59.11, -59.11, 62.87, 8.3, -53.72),
            },
            "Policy 25 Hz": {
                "values": (2.11e3, 2.11e3, 7.38e2, 1.79e3, 2.10e3),
                "reductions": (73.6, 73.6, 84.16, 65.81, 69.63),
            },
            "Policy 12.5 Hz": {
                "values": (6.10e3, 6.10e3, 2.31e3, 4.42e3, 4.59e3),
                "reductions": (23.6, 23.6, 50.41, 15.36, 33.71),
            },
        },
    },
    "3.9": {
        "train": "mixed",
        "test": "along",
        "rows": {
            "Free Fall": {"values": (8.04e3, 8.04e3, 5.95e3, 7.26e3, 7.64e3), "reductions": None},
            "Baseline": {
                "values": (1.46e4, 1.46e4, 2.08e3, 6.63e3, 9.49e3),
                "reductions": (-81.2, -81.2, 64.98, 8.67, -24.2),
            },
            "Momentum-Based": {
                "values": (1.36e4, 1.36e4, 3.22e3, 6.48e3, 1.11e4),
                "reductions": (-69.25, -69.25, 45.89, 10.7, -45.63),
            },
            "Mean-Based": {
                "values": (1.23e4, 1.23e4, 1.56e3, 4.89e3, 6.79e3),
                "reductions": (-53.47, -53.47, 73.76, 32.66, 11.2),
            },
            "Dense": {
                "values": (7.33e3, 7.33e3, 2.32e3, 4.55e3, 4.09e3),
                "reductions": (8.8, 8.8, 61.09, 37.34, 46.46),
            },
            "Policy 25 Hz": {
                "values": (3.93e3, 3.93e3, 2.14e3, 2.86e3, 2.60e3),
                "reductions": (51.1, 51.1, 63.96, 60.54, 65.92),
            },
            "Policy 12.5 Hz": {
                "values": (3.15e3, 3.15e3, 9.64e2, 1.88e3, 2.21e3),
                "reductions": (60.77, 60.77, 83.8, 74.15, 71.14),
            },
        },
    },
    "3.10": {
        "train": "mixed",
        "test": "left_bent",
        "rows": {
            "Free Fall": {"values": (5.29e3, 5.29e3, 4.05e3, 4.92e3, 5.25e3), "reductions": None},
            "Baseline": {
                "values": (1.19e4, 1.19e4, 2.42e3, 5.52e3, 9.96e3),
                "reductions": (-124.69, -124.69, 40.22, -12.27, -89.65),
            },
            "Momentum-Based": {
                "values": (5.48e3, 5.48e3, 2.67e3, 4.12e3, 5.33e3),
                "reductions": (-3.65, -3.65, 34.06, 16.35, -1.49),
            },
            "Mean-Based": {
                "values": (1.91e4, 1.91e4, 6.00e3, 1.35e4, 1.91e4),
                "reductions": (-261.52, -261.52, -48.11, -174.23, -263.63),
            },
            "Dense": {
                "values": (5.85e3, 5.85e3, 2.59e3, 4.22e3, 4.67e3),
                "reductions": (-10.62, -10.62, 36.1, 14.22, 11.03),
            },
            "Policy 25 Hz": {
                "values": (5.08e3, 5.08e3, 1.90e3, 3.43e3, 3.55e3),
                "reductions": (3.88, 3.88, 53.16, 30.22, 32.37),
            },
            "Policy 12.5 Hz": {
                "values": (5.92e3, 5.92e3, 1.67e3, 3.38e3, 3.39e3),
                "reductions": (-11.99, -11.99, 58.87, 31.34, 35.53),
            },
        },
    },
    "3.11": {
        "train": "mixed",
        "test": "right_bent",
        "rows": {
            "Free Fall": {"values": (4.55e3, 4.55e3, 2.37e3, 3.79e3, 4.49e3), "reductions": None},
            "Baseline": {
                "values": (9.31e3, 9.31e3, 2.44e3, 5.24e3, 8.68e3),
                "reductions": (-104.63, -104.63, -3.07, -38.24, -93.45),
            },
            "Momentum-Based": {
                "values": (6.88e3, 6.88e3, 2.06e3, 4.27e3, 6.31e3),
                "reductions": (-51.32, -51.32, 13.08, -12.61, -40.48),
            },
            "Mean-Based": {
                "values": (7.34e3, 7.34e3, 1.58e3, 4.86e3, 6.73e3),
                "reductions": (-61.32, -61.32, 33.32, -28.43, -49.84),
            },
            "Dense": {
                "values": (6.94e3, 6.94e3, 1.92e3, 4.59e3, 6.59e3),
                "reductions": (-52.63, -52.63, 18.94, -21.22, -46.77),
            },
            "Policy 25 Hz": {
                "values": (4.58e3, 4.58e3, 2.08e3, 2.91e3, 3.18e3),
                "reductions": (-0.71, -0.71, 12.21, 23.12, 29.08),
            },
            "Policy 12.5 Hz": {
                "values": (3.46e3, 3.46e3, 1.44e3, 1.92e3, 2.49e3),
                "reductions": (24.0, 24.0, 39.16, 49.22, 44.54),
            },
        },
    },
    "3.12": {
        "train": "mixed",
        "test": "both_bent",
        "rows": {
            "Free Fall": {"values": (7.98e3, 7.98e3, 4.66e3, 5.22e3, 6.93e3), "reductions": None},
            "Baseline": {
                "values": (1.51e4, 1.51e4, 1.18e3, 1.01e4, 1.43e4),
                "reductions": (-88.75, -88.75, 74.67, -92.59, -106.65),
            },
            "Momentum-Based": {
                "values": (1.23e4, 1.23e4, 9.69e2, 7.67e3, 1.20e4),
                "reductions": (-53.71, -53.71, 79.19, -46.92, -72.93),
            },
            "Mean-Based": {
                "values": (1.49e4, 1.49e4, 6.95e2, 4.64e3, 1.36e4),
                "reductions": (-86.21, -86.21, 85.08, 11.16, -96.54),
            },
            "Dense": {
                "values": (6.85e3, 6.85e3, 2.44e3, 4.19e3, 6.52e3),
                "reductions": (14.24, 14.24, 47.54, 19.83, 5.89),
            },
            "Policy 25 Hz": {
                "values": (6.14e3, 6.14e3, 3.95e3, 5.03e3, 5.61e3),
                "reductions": (23.07, 23.07, 15.27, 3.63, 19.0),
            },
            "Policy 12.5 Hz": {
                "values": (5.41e3, 5.41e3, 3.29e3, 4.29e3, 5.07e3),
                "reductions": (32.28, 32.28, 29.33, 17.95, 26.84),
            },
        },
    },
}

CH3_CAPTIONS = {
    "3.5": "Comparison of contact-force-related quantities for the "
    "scenario with both arms along the body across different approaches.",
    "3.6": "Comparison of contact-force-related quantities for the "
    "scenario with the left arm bent across different approaches.",
    "3.7": "Comparison of contact-force-related quantities for the "
    "scenario with the right arm bent across different approaches.",
    "3.8": "Comparison of contact-force-related quantities for the "
    "scenario with both arms bent across different approaches.",
    "3.9": "Comparison of contact-force-related quantities for the "
    "mixed scenario tested on both arms along the body, across different approaches.",
    "3.10": "Comparison of contact-force-related quantities for the "
    "mixed scenario tested with the left arm bent, across different approaches.",
    "3.11": "Comparison of contact-force-related quantities for the "
    "mixed scenario tested with the right arm bent across different approaches.",
    "3.12": "Comparison of contact-force-related quantities for the "
    "mixed scenario tested with both arms bent across different approaches.",
}
"""Captions of Tables 3.5-3.12, verbatim."""

APPENDIX_A_CAPTIONS = {
    "A.1": "Contact force distributions for each body part across the different approaches, in the case "
    "where the policy was trained with both arms along the body.",
    "A.2": "Contact force distributions for each body part across the different approaches, in the case "
    "where the policy was trained with the left arm bent.",
    "A.3": "Contact force distributions for each body part across the different approaches, in the case "
    "where the policy was trained with right arm bent.",
    "A.4": "Contact force distributions for each body part across the different approaches, in the case "
    "where the policy was trained with both arms bent.",
    "A.5": "Contact force distributions for each body part across the different approaches, in the case "
    "where the policy was trained for the mixed scenario tested on both arms along the body.",
    "A.6": "Contact force distributions for each body part across the different approaches, in the case "
    "where the policy was trained for the mixed scenario tested on the left arm bent.",
    "A.7": "Contact force distributions for each body part across the different approaches, in the case "
    "where the policy was trained for the mixed scenario tested on the right arm bent.",
    "A.8": "Contact force distributions for each body part across the different approaches, in the case "
    "where the policy was trained for the mixed scenario tested on both arms bent.",
}
"""Captions of Figures A.1-A.8 (Appendix A), verbatim."""

APPENDIX_A_PANELS = {
    "Baseline": "Baseline Reward Configuration",
    "Momentum-Based": "Momentum-Based Reward Augmentation",
    "Mean-Based": "Mean-Based Reward Reformulation",
    "Dense": "Dense Reward Formulation",
    "Policy 25 Hz": "Controller Frequency Configuration: 25 Hz",
    "Policy 12.5 Hz": "Controller Frequency Configuration: 12.5 Hz",
}
"""Sub-captions (a)-(f) of every Appendix A figure, keyed by the table row label of the method."""

# Tables 4.3 and 4.4 (sections 4.3.3, 4.4), transcribed by hand as printed. Per row: T-Delta-M, TS,
# the success mean and std, the failure mean and std (None where nothing is printed). The thesis
# mixes units: Table 4.3 prints T-Delta-M and the two means in percent but TS and the stds as
# fractions (under "(%)" headers); Table 4.4 prints T-Delta-M and TS in percent, the means and stds
# as fractions. `units` says which, per column, so that a reader can bring them to fractions.
CH4_COLUMNS = ("t_delta_m", "ts", "s_delta_m", "s_delta_std", "f_delta_m", "f_delta_std")
CH4_TABLES: dict[str, dict] = {
    "4.3": {
        "units": ("percent", "fraction", "percent", "fraction", "percent", "fraction"),
        "rows": {
            "Large": (-2.69, 0.54, 26.02, 0.1675, -35.87, 0.2778),
            "Medium": (33.7, 0.92, 38.82, 0.1569, -26.0, 0.2245),
            "Small": (32.6, 0.94, 35.58, 0.1523, -15.02, None),
        },
    },
    "4.4": {
        "units": ("percent", "percent", "fraction", "fraction", "fraction", "fraction"),
        "rows": {
            "Multi-policy with clustering": (13.79, 72.00, 0.34, 0.1804, -0.37, 0.4124),
            "Single-policy with cluster information": (11.26, 65.44, 0.39, 0.2193, -0.41, 0.3609),
            "Single-policy w/o clustering information": (5.11, 61.12, 0.38, 0.2133, -0.47, 0.4972),
            "Curriculum learning": (-23.63, 39.36, 0.25, 0.1713, -0.55, 0.5375),
        },
    },
}

CH4_CAPTIONS = {
    "4.3": "Metrics used to evaluate the policies for each cluster group. Each metric is computed over 20 "
    "test episodes for every initial pose within the corresponding cluster.",
    "4.4": "Metrics used to evaluate the different RL approaches. Each metric is computed across 20 test "
    "episodes for each of the 625 initial poses used for clustering.",
}
"""Captions of Tables 4.3 and 4.4, verbatim."""
