"""The k-step policy families: Gaussian MLP (PPO, PPO-Multi), dLDS (dLDS, its ablations,
O-LDS) and NDP (NDP, NDP-Residual), each built from a run's settings by ``from_settings``.
"""
