"""
ROS 2 nodes of cdpr_fk (one node per module, each with main()).

Importing this package (which every console script does first) limits
numpy's BLAS to one thread: the per-message work is tiny, and BLAS worker
threads spinning on a 2-core controller PC cost more than they give (the
first cold start was seen to take 10-15 s instead of 0.5 s). A user's own
setting wins.
"""
import os

for _var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(_var, '1')
