"""The execution of runs: a request made jobs, planned against the store, run on the local or
the dask backend (one process or worker each), trained into their run directories, and shown
as they go. Imports storage/ and below.
"""
