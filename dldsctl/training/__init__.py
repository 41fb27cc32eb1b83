"""Training one run in memory: the algorithm registry and policies, the sampler, PPO, the
optimiser, the compiled update, the trainer and the throughput bench. Imports lfd/ and below;
knows nothing of files (runs/ stores what it makes).
"""
