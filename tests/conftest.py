"""Test-session settings shared by every test file."""

import os

# One BLAS thread per process: on a 2-core machine shared with other work, OpenBLAS's default of one
# thread per core stalls (GP training at n = 200 measured 50 s against 0.5 s single-threaded). This takes
# effect only when numpy has not been imported yet, which holds when pytest loads this file first.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
