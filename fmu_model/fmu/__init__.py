"""FMI 2.0 co-simulation FMU of the buried beam (pythonfmu): slave, builder, checks (docs/fmu.md)."""

from .builder import build_fmu
from .interface import VARIABLES

__all__ = ["VARIABLES", "build_fmu"]
