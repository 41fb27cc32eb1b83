"""Metaworld 3: task names (the paper's -v2 aliases), seeded batches of envs, scripted experts.

Imports maths/ and the bottom utilities only.
"""
