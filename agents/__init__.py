"""hotspot-swarm: agents/, one robot's brain (robot.py, gp/, planning/) and the programs around it (programs/)."""

#: The version: it moves when behaviour does (CHANGELOG.md); pyproject.toml reads it from here.
__version__ = "0.2.0"

import os as _os

# One robot, one core: every robot is its own process, so a multithreaded BLAS in each of them
# oversubscribes the machine (measured on 2 cores under load: Cholesky of 350 x 350 took 311 ms
# with OpenBLAS's default threads, 1.5 ms with one). Set before numpy loads; users may override.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

import sys as _sys


class _NumbaWithoutCffi:
    """Import hook: numba imports cffi (and cffi its C parser, pycparser, about 0.1 s of CPU per
    process that loads the compiled search) only to type cffi functions called from compiled
    code, and the project compiles none. So while numba's cffi support module is importing,
    cffi is reported missing, which is numba's own path for an installation without cffi
    (`cffi_utils.SUPPORTED` false). Any other importer of cffi gets it as usual."""

    def find_spec(self, name, path=None, target=None):
        if name == "cffi":
            f = _sys._getframe(1)
            while f is not None:
                if f.f_globals.get("__name__") == "numba.core.typing.cffi_utils":
                    raise ImportError("cffi: not needed by the project's compiled code")
                f = f.f_back
        return None


if not any(type(h).__name__ == "_NumbaWithoutCffi" for h in _sys.meta_path):
    _sys.meta_path.insert(0, _NumbaWithoutCffi())
