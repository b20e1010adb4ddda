"""hotspot-swarm: agents/, one robot's brain (robot.py, gp/, planning/) and the programs around it, in rooms
(plan/, system/, results/, mission/, experiments/, cli/; docs/DESIGN.md)."""

#: The version: it moves when behaviour does (CHANGELOG.md); pyproject.toml reads it from here.
__version__ = "0.2.0"

# One BLAS thread per process is the entry points' business (agents/system/environment.py):
# importing the package changes nothing of the process's environment.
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
