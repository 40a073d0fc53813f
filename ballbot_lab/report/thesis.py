"""Values published in the thesis, transcribed for `report --paper`.

Free Fall rows of Tables 3.5-3.8 (newtons), columns in the order of `metrics.METRICS`. Tables 3.9-3.12
repeat the same free-fall rows for the mixed policy.
"""

from __future__ import annotations

FREE_FALL = {
    "along": (8.04e3, 8.04e3, 5.95e3, 7.26e3, 7.64e3),       # Table 3.5
    "left_bent": (5.29e3, 5.29e3, 4.05e3, 4.92e3, 5.25e3),   # Table 3.6
    "right_bent": (4.55e3, 4.55e3, 2.37e3, 3.79e3, 4.49e3),  # Table 3.7
    "both_bent": (7.98e3, 7.98e3, 4.66e3, 5.22e3, 6.93e3),   # Table 3.8
}
FREE_FALL_TABLES = {"along": "3.5", "left_bent": "3.6", "right_bent": "3.7", "both_bent": "3.8"}
