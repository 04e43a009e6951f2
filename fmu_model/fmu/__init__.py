"""FMI 2.0 co-simulation FMUs of the buried beam, native (C) or pythonfmu, one interface (docs/fmu.md)."""

from .builder import Runtime, build_fmu
from .interface import VARIABLES

__all__ = ["VARIABLES", "Runtime", "build_fmu"]
