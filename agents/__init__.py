"""hotspot-swarm: agents/, one robot's brain (robot.py, gp/, planning/) and the programs around it (programs/)."""

#: The version: it moves when behaviour does (CHANGELOG.md); pyproject.toml reads it from here.
__version__ = "0.2.0"

import os as _os

# One robot, one core: every robot is its own process, so a multithreaded BLAS in each of them
# oversubscribes the machine (measured on 2 cores under load: Cholesky of 350 x 350 took 311 ms
# with OpenBLAS's default threads, 1.5 ms with one). Set before numpy loads; users may override.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")
