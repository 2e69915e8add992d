"""Suite-wide settings: one torch/OpenMP thread per process.

The suite runs the API, Celery workers and pytest side by side on a 2-core machine; torch's default
of one intra-op thread per core makes small fits spin against those processes (an R_s fit measured
5-10x slower). Subprocesses (workers, servers) inherit the setting.
"""
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")
