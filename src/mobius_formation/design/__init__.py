"""Design tools on top of simulation: parameter sweeps (Dask), the gain tuner
(Optuna), baselines, random scenarios.  May import every layer below ``cli`` except ``robot``'s
transports.
"""
