"""Exception root of granbeam: every error the project raises derives from it."""

from __future__ import annotations

import math


class GranbeamError(Exception):
    """Root of every granbeam error."""


MAX_ECHO_CHARACTERS = 160  # of a value echoed in an error: a million-element array is not printed back


def echo(value: object, limit: int = MAX_ECHO_CHARACTERS) -> str:
    """``repr(value)`` cut to ``limit`` characters, saying how long it was; a long list or
    string is cut before ``repr`` builds the whole text."""
    if isinstance(value, (list, tuple)) and len(value) > limit:
        return f"{echo(type(value)(value[:limit]), limit)[:limit]}... ({len(value)} elements)"
    if isinstance(value, (str, bytes)) and len(value) > limit:
        return f"{value[:limit]!r}... ({len(value)} characters)"
    if isinstance(value, dict) and len(value) > limit:
        return f"{{...}} ({len(value)} keys)"
    try:
        text = repr(value)
    except RecursionError:  # a value nested thousands deep
        return f"<a {type(value).__name__} nested too deep to print>"
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


class ParameterError(GranbeamError, ValueError):
    """A parameter is outside its allowed range; the message names both (the value echoed
    at most ``MAX_ECHO_CHARACTERS`` long)."""

    def __init__(self, name: str, value: object, allowed: str, hint: str = "") -> None:
        self.name = name
        self.value = value
        self.allowed = allowed
        message = f"{name} = {echo(value)} is out of range: allowed {allowed}"
        if hint:
            message += f"; {hint}"
        super().__init__(message)

    def __reduce__(self):
        """Pickled with its fields and message, so an error in a worker process (a sweep on
        ``ProcessPoolExecutor`` or Dask) reaches the parent as itself, not as a broken pool."""
        return _restore_parameter_error, (type(self), self.name, self.value, self.allowed, self.args)


def _restore_parameter_error(cls, name, value, allowed, args):
    error = cls.__new__(cls)
    error.name, error.value, error.allowed, error.args = name, value, allowed, args
    return error


class SolverError(GranbeamError, RuntimeError):
    """The integration could not go on for a numerical reason (not a physical escape)."""


def check_finite(name: str, value: float) -> float:
    """Return ``value`` as float, or raise ParameterError if it is NaN or infinite."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ParameterError(name, value, "a finite real number") from None
    if not math.isfinite(number):
        raise ParameterError(name, value, "a finite real number")
    return number


def check_positive(name: str, value: float) -> float:
    number = check_finite(name, value)
    if number <= 0.0:
        raise ParameterError(name, value, "> 0")
    return number


def check_non_negative(name: str, value: float) -> float:
    number = check_finite(name, value)
    if number < 0.0:
        raise ParameterError(name, value, ">= 0")
    return number


def check_open_interval(name: str, value: float, low: float, high: float) -> float:
    number = check_finite(name, value)
    if not low < number < high:
        raise ParameterError(name, value, f"{low} < {name} < {high}")
    return number
