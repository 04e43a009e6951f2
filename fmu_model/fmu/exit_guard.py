"""Keeps the pythonfmu 0.7 wrapper from freeing its interpreter state twice at exit.

The wrapper holds its ``PyState`` in a static ``std::shared_ptr`` and resets
it from a library destructor (``__attribute__((destructor))``). Its regex
code has STB_GNU_UNIQUE symbols, so glibc never unloads the library on
dlclose: at process exit the static's destructor (an exit handler) deletes the
PyState, then the library destructor resets the already destroyed pointer and
deletes it again. Valgrind shows the read of the freed block; glibc often
aborts afterwards ("corrupted double-linked list" from a later free), in about
half of the runs of a host that loads a numba-using slave.

The wrapper exports ``finalizePythonInterpreter`` (the function its
destructor calls). Registering it with ``__cxa_atexit`` when the first
instance of a library copy is made puts it ahead of the static's destructor
(exit handlers run last-registered first): the pointer is reset once, while it
is alive, and both later resets find it empty. A host that embeds Python only
through the wrapper gets its ``Py_Finalize`` there, before other libraries'
static destructors. The library is opened once more here so that it stays
loaded until the handler has run, even where dlclose could unload it.
"""

from __future__ import annotations

import ctypes
import sys
from pathlib import Path

_REGISTERED: dict[str, ctypes.CDLL] = {}


def wrapper_library(resources: str | None, model_identifier: str) -> Path | None:
    """The wrapper library of the FMU unpacked around ``resources`` (None if absent)."""
    if not resources:
        return None
    path = Path(resources).parent / "binaries" / "linux64" / f"{model_identifier}.so"
    return path if path.is_file() else None


def guard(resources: str | None, model_identifier: str) -> bool:
    """Register the wrapper's own reset at exit for this library copy (once).
    Returns whether the copy is guarded."""
    if not sys.platform.startswith("linux"):
        return False
    path = wrapper_library(resources, model_identifier)
    if path is None:
        return False
    key = str(path.resolve())
    if key in _REGISTERED:
        return True
    library = ctypes.CDLL(key)  # the loaded copy: dlopen matches it by file
    try:
        reset = library.finalizePythonInterpreter
    except AttributeError:
        return False
    libc = ctypes.CDLL(None)
    register = libc.__cxa_atexit
    register.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
    register.restype = ctypes.c_int
    # void finalizePythonInterpreter(void) ignores the void* an exit handler gets
    if register(ctypes.cast(reset, ctypes.c_void_p), None, None) != 0:
        return False
    _REGISTERED[key] = library
    return True
