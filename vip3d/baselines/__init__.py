"""Baselines that run through the same predict/eval path as ViP3D: box trackers, a trajectory-only
predictor, the traditional pipelines and the Table 2 prediction-input ablations."""
