"""Runs on disk and their execution: config keys and checks, the run store and checkpoints,
a trained run's evaluation, the local executor and the dask backend. Imports training/ and below.
"""
