"""Scoring predictions: the paper's metrics (``metrics``), the visual report, LPIPS and the baselines."""
