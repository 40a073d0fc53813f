"""Chapter 3: the fall experiments. Specs, the fall task and rewards, its VecEnv and gym env, the
free-fall and policy jobs, the physics convergence study and the calibration to the thesis' Free Fall
rows."""
