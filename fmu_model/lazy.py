"""Public names of a package loaded on first use (PEP 562), so that importing a light module
of the package (options, errors, the scene parser) does not import numba, scipy or zenoh;
and numba's target loaded without the optional packages it probes."""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable


def lazy_exports(package: str, exports: dict[str, str], namespace: dict) -> tuple[Callable, Callable]:
    """``__getattr__`` and ``__dir__`` of ``package`` whose ``exports`` map a public name to the
    submodule that defines it; a name, once loaded, is kept in the package's ``namespace``."""

    def __getattr__(name: str):
        module = exports.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f".{module}", package), name)
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(exports))

    return __getattr__, __dir__


# numba modules that probe an optional package when numba's CPU target first loads (the first
# kernel call, even from the cache), and the package each probes
_NUMBA_PROBES = {
    # 0.3 s: BLAS or a plain loop for the inner product inside np.cov and np.corrcoef
    "numba.np.arraymath": "scipy.linalg.cython_blas",
    # 0.06 s: typing of cffi functions passed to a kernel
    "numba.core.typing.cffi_utils": "cffi",
}


def load_numba_target_without_extras() -> None:
    """Import numba's target modules without the optional packages they probe (scipy.linalg, cffi).

    granbeam's kernels call neither np.cov/np.corrcoef nor cffi functions. np.dot and
    np.linalg look for BLAS again when a kernel using them compiles, so they still work;
    cffi functions would not type in this process. A module already loaded is left alone.
    """
    for module, probed in _NUMBA_PROBES.items():
        if module in sys.modules or probed in sys.modules:
            continue
        sys.modules[probed] = None  # its import raises ImportError: numba's "not installed"
        try:
            importlib.import_module(module)
        finally:
            del sys.modules[probed]
