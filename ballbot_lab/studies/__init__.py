"""Studies that generate sweeps of other kinds and read their results back: the physics convergence
study (free falls at halved time steps) and `tune` (an Optuna search over policy runs)."""
