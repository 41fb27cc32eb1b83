"""The run store on disk: a run's address and directory, its files (config.yaml, metrics.csv
and the metrics row they hold, checkpoints, provenance, done and its digests), the integrity of
a finished run, the expert's references, and trained policies read back out of it (evaluation,
export, rendering). Imports training/ and below; runs/ executes runs into it.
"""
