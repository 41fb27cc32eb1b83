"""The equations: LDS units (Eq. 6-19 of the paper) and DMPs (the NDP baseline).

Tensors and arrays in, tensors and arrays out; no I/O, no training. Imports nothing of dldsctl.
"""
