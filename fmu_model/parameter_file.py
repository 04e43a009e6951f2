"""The bead load and beam damping as a file: what ``granbeam identify`` writes and every command,
scene and FMU build takes (``--parameters PARAMS.toml``, a scene's ``[plant.load]`` and
``[plant.damping]``), in SI (docs/model.md section 1)::

    [load]
    linear_stiffness = 2.3e6      # k_L, N/m^2
    cubic_stiffness = -1.6e15     # k_N, N/m^4
    order = 1.493                 # q, 1 < q < 2
    viscous_coefficient = 47.78   # beta_0, N s^q/m^2

    [damping]
    modal = 5.10912               # c, N s/m

Every key is optional: an absent one keeps the preset's value. Unknown tables and keys are
refused by name, so a misspelt key never silently leaves the preset's value in place.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, fields, replace
from pathlib import Path

from .errors import ParameterError
from .parameters import BeamSystem

# the keys of [load] and [damping] (a LoadParameters field each; [damping] modal is modal_damping)
LOAD_KEYS = ("linear_stiffness", "cubic_stiffness", "order", "viscous_coefficient")
DAMPING_KEYS = ("modal",)
MAX_FILE_BYTES = 1 << 20  # a parameters file is a few hundred bytes; a larger one is not one


@dataclass(frozen=True)
class LoadParameters:
    """Values that replace a physical preset's bead load and modal damping (SI); None keeps the
    preset's. Validated by building the ``GranularLoad`` and ``Damping`` they give."""

    linear_stiffness: float | None = None  # k_L, N/m^2
    cubic_stiffness: float | None = None  # k_N, N/m^4
    order: float | None = None  # q
    viscous_coefficient: float | None = None  # beta_0, N s^q/m^2
    modal_damping: float | None = None  # c, N s/m

    def __post_init__(self) -> None:
        for item in fields(self):
            value = getattr(self, item.name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float))
                                      or not math.isfinite(value)):
                raise ParameterError(self.variable(item.name), value, "a finite number")
        self.apply(BeamSystem())  # the ranges of GranularLoad and Damping

    @staticmethod
    def variable(field_name: str) -> str:
        """The FMU variable (and file key) of a field: ``load.order``, ``damping.modal``."""
        return "damping.modal" if field_name == "modal_damping" else f"load.{field_name}"

    def apply(self, system: BeamSystem) -> BeamSystem:
        """``system`` with these values in place of its own."""
        load = {key: getattr(self, key) for key in LOAD_KEYS if getattr(self, key) is not None}
        damping = {} if self.modal_damping is None else {"modal": self.modal_damping}
        return replace(system, load=replace(system.load, **load), damping=replace(system.damping, **damping))

    def values(self) -> dict[str, float]:
        """The values given, by FMU variable name (``load.linear_stiffness``, ...)."""
        return {self.variable(item.name): getattr(self, item.name) for item in fields(self)
                if getattr(self, item.name) is not None}

    @classmethod
    def from_values(cls, values: dict[str, float]) -> LoadParameters:
        """The inverse of ``values``: from a dict keyed by FMU variable name (``load.order``, ...)."""
        by_variable = {cls.variable(item.name): item.name for item in fields(cls)}
        unknown = sorted(set(values) - set(by_variable))
        if unknown:
            raise ParameterError("parameter", unknown[0], ", ".join(by_variable))
        return cls(**{by_variable[name]: value for name, value in values.items()})

    @classmethod
    def of(cls, system: BeamSystem) -> LoadParameters:
        """Every value of ``system``'s load and damping (its modal damping must be given)."""
        load = system.load
        return cls(*(getattr(load, key) for key in LOAD_KEYS), modal_damping=system.damping.modal)

    @classmethod
    def from_tables(cls, data: dict, where: str = "") -> LoadParameters:
        """From ``{"load": {...}, "damping": {...}}``; ``where`` prefixes the names in errors
        (``plant.`` for a scene)."""
        if not isinstance(data, dict):
            raise ParameterError(f"{where}load", type(data).__name__, "tables [load] and [damping]")
        unknown = sorted(set(data) - {"load", "damping"})
        if unknown:
            raise ParameterError(f"{where}{unknown[0]}", "(a table)", "[load] or [damping]")
        values: dict[str, float] = {}
        for table, keys in (("load", LOAD_KEYS), ("damping", DAMPING_KEYS)):
            given = data.get(table, {})
            if not isinstance(given, dict):
                raise ParameterError(f"{where}{table}", _short(given), f"a table with keys {', '.join(keys)}")
            for key, value in given.items():
                if key not in keys:
                    raise ParameterError(f"{where}{table}.{_short(key)}", _short(value),
                                         f"a key of [{table}]: {', '.join(keys)}")
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    raise ParameterError(f"{where}{table}.{key}", _short(value), "a number")
                values["modal_damping" if table == "damping" else key] = float(value)
        try:
            return cls(**values)
        except ParameterError as error:
            raise ParameterError(f"{where}{error.name}", error.value, error.allowed) from None

    def to_toml(self, comment: str = "") -> str:
        """The file text; ``comment`` lines go first, each prefixed with '# '."""
        lines = [f"# {line}" for line in comment.splitlines()]
        for table, keys in (("load", LOAD_KEYS), ("damping", ("modal_damping",))):
            given = [(key, getattr(self, key)) for key in keys if getattr(self, key) is not None]
            if given:
                lines += ["", f"[{table}]"] + [f"{'modal' if key == 'modal_damping' else key} = {value!r}"
                                              for key, value in given]
        return "\n".join(lines).lstrip("\n") + "\n"


def _short(value: object, limit: int = 60) -> str:
    text = repr(value) if not isinstance(value, str) else value
    return text if len(text) <= limit else text[:limit] + "..."


def load_parameters(path: str | Path) -> LoadParameters:
    """Read a parameters file; a bad file raises ``ParameterError`` naming the file and key."""
    path = Path(path)
    try:
        if path.stat().st_size > MAX_FILE_BYTES:
            raise ParameterError("--parameters", str(path), f"a parameters file of at most {MAX_FILE_BYTES} bytes")
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError, RecursionError) as error:
        raise ParameterError("--parameters", str(path), f"a TOML file ({_short(str(error), 120)})") from None
    except OSError as error:
        raise ParameterError("--parameters", str(path), f"a readable file ({error.strerror or error})") from None
    try:
        return LoadParameters.from_tables(data)
    except ParameterError as error:
        raise ParameterError(f"{path}: {error.name}", error.value, error.allowed) from None


