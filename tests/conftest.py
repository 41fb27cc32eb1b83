"""Shared fixtures: one CPU thread per test process, as every run process uses."""

import torch

torch.set_num_threads(1)
