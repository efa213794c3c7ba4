"""Model specifications: a drive's parameters as data, with units and sources.

A model file (``models/*.toml``) holds the plant (Table 1), the backlash, the
scenario, the engine's numerical settings, the GA, the settings of the CI
check and, for the paper, what it published. Every entry is
``name = { value = ..., unit = "...", source = "..." }``; the loader checks
the unit against the expected one, rejects unknown and missing keys,
non-finite numbers, non-positive inertias, stiffness and time constants, and
names the key and the file in its one-line message.

The paper's file is package data, ``study/models/paper.toml`` (the checkout's
``models/paper.toml`` is a symlink to it), so ``load_model()`` finds it
wherever the package is installed.

Example
-------
>>> import study
>>> model = study.load_model()
>>> model.plant.Jm, model.plant.Td
(0.4, 0.006)
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from dataclasses import asdict, dataclass, field, replace
from functools import cached_property
from pathlib import Path
from typing import Any

from .errors import StudyError

# package data (pyproject.toml [tool.setuptools.package-data]), so an installed wheel has it too
MODELS_DIR = Path(__file__).resolve().parent / "models"
PAPER_MODEL = MODELS_DIR / "paper.toml"

# name -> (unit, must be strictly positive)
PLANT_KEYS: dict[str, tuple[str, bool]] = {
    "Jm": ("kg*m^2", True),
    "Jl": ("kg*m^2", True),
    "bm": ("N*m*s/rad", False),
    "bl": ("N*m*s/rad", False),
    "k": ("N*m/rad", True),
    "b": ("N*m*s/rad", True),
    "Td": ("s", True),
    "Tc": ("s", True),
}
BACKLASH_KEYS = {"deg": ("deg", False), "model": ("-", False)}
SCENARIO_KEYS = {"r0": ("rad/s", True), "horizon": ("s", True)}
NUMERICS_KEYS = {
    "h": ("s", True),
    "h_pi": ("s", True),
    "divergence_bound": ("-", True),
    "max_switches_per_step": ("-", True),
}
PUBLISHED_KEYS = {
    "kp": "N*m*s/rad",
    "ki": "N*m/rad",
    "kp1": "variant-dependent",
    "kd1": "variant-dependent",
    "itae": "rad*s",
    "overshoot_pct": "%",
    "rise_time_s": "s",
    "overshoot_limit_pct": "%",
}
BACKLASH_MODELS = ("none", "deadzone", "physical")
STRING_KEYS = {"backlash.model", "ga.reading", "ga.initial"}
LIST_KEYS = {"ga.lower", "ga.upper"}
# counts: a whole number, never silently truncated
INTEGER_KEYS = {"numerics.max_switches_per_step", "ga.population", "ga.generations", "ga.matlab_elite_count",
                "ga.budget", "targets.ci_population", "targets.ci_generations", "targets.ci_seed"}
META_KEYS = ("name", "title", "citation")  # [meta]: plain strings, no units
GA_KEYS = {
    "reading": ("-", False), "population": ("-", True), "selection_rate": ("-", True),
    "mutation_rate": ("-", False), "generations": ("-", True), "lower": ("kp, ki, kp1, kd1", False),
    "upper": ("kp, ki, kp1, kd1", True), "initial": ("-", False), "overshoot_limit_pct": ("%", True),
    "penalty_infeasible": ("-", True), "penalty_unstable": ("-", True), "matlab_elite_count": ("-", False),
    "matlab_crossover_fraction": ("-", False), "budget": ("simulations", True),
}
# the settings of the CI check of the GA; the engine's regression values are in tests/data/regression.toml
TARGET_KEYS = {
    "ci_population": ("-", True), "ci_generations": ("-", True), "ci_seed": ("-", False),
    "ci_itae_max": ("rad*s", True),
}
MAX_MODEL_BYTES = 1 << 20  # a model file is a few KiB; more is a wrong path (a device, a data file)
SECTIONS = ("meta", "plant", "backlash", "scenario", "numerics", "published", "ga", "targets")


@dataclass(frozen=True)
class PlantParams:
    """Table 1: the two-mass drive and its actuator, SI units.

    Attributes
    ----------
    Jm, Jl : float
        Motor and load moments of inertia, kg m^2.
    bm, bl : float
        Motor and load viscous damping, N m s/rad.
    k : float
        Shaft stiffness, N m/rad.
    b : float
        Shaft damping (``c`` in SPEC), N m s/rad.
    Td, Tc : float
        Actuator transport delay and lag time constant, s.
    """

    Jm: float
    Jl: float
    bm: float
    bl: float
    k: float
    b: float
    Td: float
    Tc: float

    def as_dict(self) -> dict[str, float]:
        # PLANT_KEYS are the fields (the loader builds a plant from them); dataclasses.fields took 3 us a call
        return {name: getattr(self, name) for name in PLANT_KEYS}


@dataclass(frozen=True)
class Numerics:
    """Settings of the default engine: step ``h`` (s), divergence bound (x r0), chatter cap.

    ``h_pi`` (s, optional: ``h`` where unset) is the step of variant ``pi``,
    which has no derivative path: its delayed signal's curvature does not jump
    where a switch's kink reaches the plant, so the delayed signal is smoother
    and a longer step keeps the accuracy contract (measured:
    docs/speed-history.md). :meth:`step` picks the step of a variant.
    """

    h: float = 0.001
    divergence_bound: float = 1000.0
    max_switches_per_step: int = 16
    h_pi: float | None = None

    def step(self, variant: str) -> float:
        """The exact engine's step (s) for ``variant``.

        Examples
        --------
        >>> n = Numerics(h=0.001, h_pi=0.0015)
        >>> n.step("pi"), n.step("feedback")
        (0.0015, 0.001)
        """
        return self.h_pi if variant == "pi" and self.h_pi is not None else self.h


@dataclass(frozen=True)
class Model:
    """A loaded model file: plant, backlash default, scenario, numerics and extras.

    ``ga``, ``targets`` and ``published`` are kept as plain mappings of
    values (units stripped) for the later stages that read them.
    """

    name: str
    path: str
    sha256: str
    plant: PlantParams
    backlash_deg: float = 1.0
    backlash_model: str = "physical"
    r0: float = 1.0
    horizon: float = 5.0
    numerics: Numerics = field(default_factory=Numerics)
    published: dict[str, float] = field(default_factory=dict)
    ga: dict[str, Any] = field(default_factory=dict)
    targets: dict[str, Any] = field(default_factory=dict)
    sources: dict[str, str] = field(default_factory=dict)

    @property
    def fingerprint(self) -> str:
        """Hash of everything that determines a simulation or a GA run.

        The plant, backlash, scenario, numerics and ``[ga]``; not ``[published]``,
        ``[targets]``, ``[meta]`` or the sources, so that editing a CI target or a
        comment does not invalidate campaign results.
        """
        blob = json.dumps({"plant": self.plant.as_dict(), "backlash": [self.backlash_model, self.backlash_deg],
                           "scenario": [self.r0, self.horizon], "numerics": asdict(self.numerics), "ga": self.ga},
                          sort_keys=True, default=str)
        return hashlib.sha256(blob.encode()).hexdigest()

    @cached_property  # a model is frozen
    def published_gains(self) -> tuple[float, float, float, float]:
        """Table 3's gains ``(kp, ki, kp1, kd1)``."""
        try:
            return tuple(float(self.published[k]) for k in ("kp", "ki", "kp1", "kd1"))
        except KeyError as exc:
            raise StudyError(
                f"{self.path}: [published] has no {exc.args[0]}; give --gains explicitly"
            ) from None


def with_plant(model: Model, **changes: float) -> Model:
    """The model with some Table 1 parameters changed, validated, and steps that still divide ``Td``.

    The exact engine needs ``Td = m h`` with whole ``m``: when ``Td`` changes,
    ``h`` (and ``h_pi``) become the largest ``Td / m`` not above the model's own.

    Examples
    --------
    >>> m = with_plant(load_model(), k=2 * 3300.0, Td=0.0045)
    >>> m.plant.k, round(m.numerics.h, 6)
    (6600.0, 0.0009)
    """
    unknown = set(changes) - set(PLANT_KEYS)
    if unknown:
        raise StudyError(f"unknown plant parameter(s) {sorted(unknown)}; use {list(PLANT_KEYS)}")
    for key, value in changes.items():
        _entry("with_plant", "plant", key, {"value": value, "unit": PLANT_KEYS[key][0]}, PLANT_KEYS[key][0],
               PLANT_KEYS[key][1], {})
    plant = replace(model.plant, **{k: float(v) for k, v in changes.items()})
    def divides(h0):
        return None if h0 is None else plant.Td / math.ceil(plant.Td / h0 - 1e-9)
    numerics = replace(model.numerics, h=divides(model.numerics.h), h_pi=divides(model.numerics.h_pi))
    return replace(model, plant=plant, numerics=numerics)


def _entry(path: str, section: str, key: str, raw: Any, unit: str, positive: bool, sources):
    where = f"{path}: [{section}] {key}"
    if not isinstance(raw, dict):
        raise StudyError(f"{where} must be a table {{ value = ..., unit = \"{unit}\" }}")
    unknown = set(raw) - {"value", "unit", "source"}
    if unknown:
        raise StudyError(f"{where} has unknown field(s) {sorted(unknown)}; allowed: value, unit, source")
    if "value" not in raw or "unit" not in raw:
        raise StudyError(f"{where} needs both 'value' and 'unit' (unit \"{unit}\")")
    if raw["unit"] != unit:
        raise StudyError(f"{where} has unit \"{raw['unit']}\"; expected \"{unit}\" (SI, see models/paper.toml)")
    value = raw["value"]
    if "source" in raw:
        sources[f"{section}.{key}"] = str(raw["source"])
    if isinstance(value, str) and f"{section}.{key}" in STRING_KEYS:
        return value
    if f"{section}.{key}" in LIST_KEYS:
        if not isinstance(value, list):
            raise StudyError(f"{where} must be a list of 4 numbers ({unit}), got {value!r}")
        return [_entry(path, section, f"{key}[{i}]", {"value": v, "unit": unit}, unit, positive, {})
                for i, v in enumerate(value)]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise StudyError(f"{where} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise StudyError(f"{where} must be finite, got {value}")
    if positive and value <= 0:
        raise StudyError(f"{where} must be > 0, got {value}")
    if not positive and value < 0:
        raise StudyError(f"{where} must be >= 0, got {value}")
    if f"{section}.{key}" in INTEGER_KEYS and value != int(value):
        raise StudyError(f"{where} must be a whole number, got {value}")
    return value


def _meta(path: str, data: dict) -> dict:
    """``[meta]``: the model's name, title and citation, each a string (all optional)."""
    meta = data.get("meta", {})
    if not isinstance(meta, dict):
        raise StudyError(f"{path}: [meta] must be a table (name, title, citation), got {meta!r}")
    unknown = set(meta) - set(META_KEYS)
    if unknown:
        raise StudyError(f"{path}: [meta] has unknown key(s) {sorted(unknown)}; allowed: {list(META_KEYS)}")
    for key, value in meta.items():
        if not isinstance(value, str):
            raise StudyError(f"{path}: [meta] {key} must be a string, got {value!r}")
    return meta


def _section(path, data, section, keys, required, sources):
    table = data.get(section, {})
    if not isinstance(table, dict):
        raise StudyError(f"{path}: [{section}] must be a table")
    unknown = set(table) - set(keys)
    if unknown:
        raise StudyError(f"{path}: [{section}] has unknown key(s) {sorted(unknown)}; allowed: {sorted(keys)}")
    missing = [k for k in keys if k not in table]
    if required and missing:
        raise StudyError(f"{path}: [{section}] is missing {missing}")
    out = {}
    for key, spec in keys.items():
        if key in table:
            unit, positive = spec if isinstance(spec, tuple) else (spec, False)
            out[key] = _entry(path, section, key, table[key], unit, positive, sources)
    return out


def load_model(path: str | Path | None = None) -> Model:
    """Read and validate a model file.

    Parameters
    ----------
    path : str or Path, optional
        A TOML model file; default the paper's, :data:`PAPER_MODEL`.

    Returns
    -------
    Model

    Raises
    ------
    StudyError
        With a one-line message naming the file and the key at fault.
    """
    if path is not None and str(path).strip() == "":
        raise StudyError("the model file's name is empty; pass a TOML file to --model (default models/paper.toml)")
    path = Path(path) if path is not None else PAPER_MODEL
    try:
        with open(path, "rb") as fh:
            blob = fh.read(MAX_MODEL_BYTES + 1)  # bounded: --model /dev/zero read until the memory ran out
    except OSError as exc:
        raise StudyError(f"cannot read model file {path}: {exc.strerror}; pass an existing TOML file to --model") from None
    if len(blob) > MAX_MODEL_BYTES:
        raise StudyError(f"{path} is larger than {MAX_MODEL_BYTES // 1024} KiB: not a model file (models/paper.toml "
                         "is 6 KiB)")
    try:
        data = tomllib.loads(blob.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        msg = str(exc).splitlines()[0]
        raise StudyError(f"{path} is not valid TOML ({msg})") from None
    spath = str(path)
    unknown = set(data) - set(SECTIONS)
    if unknown:
        raise StudyError(f"{spath}: unknown section(s) {sorted(unknown)}; allowed: {list(SECTIONS)}")
    if "plant" not in data:
        raise StudyError(f"{spath}: no [plant] section (Jm, Jl, bm, bl, k, b, Td, Tc)")
    sources: dict[str, str] = {}
    plant = PlantParams(**_section(spath, data, "plant", PLANT_KEYS, True, sources))
    backlash = _section(spath, data, "backlash", BACKLASH_KEYS, False, sources)
    scenario = _section(spath, data, "scenario", SCENARIO_KEYS, False, sources)
    num = _section(spath, data, "numerics", NUMERICS_KEYS, False, sources)
    published = _section(spath, data, "published", PUBLISHED_KEYS, False, sources)
    bmodel = backlash.get("model", "physical")
    if bmodel not in BACKLASH_MODELS:
        raise StudyError(f"{spath}: [backlash] model {bmodel!r} is unknown; use one of {list(BACKLASH_MODELS)}")
    numerics = Numerics(
        h=num.get("h", Numerics.h),
        h_pi=num.get("h_pi"),
        divergence_bound=num.get("divergence_bound", Numerics.divergence_bound),
        max_switches_per_step=int(num.get("max_switches_per_step", Numerics.max_switches_per_step)),
    )
    meta = _meta(spath, data)
    return Model(
        name=str(meta.get("name", path.stem)),
        path=spath,
        sha256=hashlib.sha256(blob).hexdigest(),
        plant=plant,
        backlash_deg=backlash.get("deg", 1.0),
        backlash_model=bmodel,
        r0=scenario.get("r0", 1.0),
        horizon=scenario.get("horizon", 5.0),
        numerics=numerics,
        published=published,
        ga=_section(spath, data, "ga", GA_KEYS, False, sources),
        targets=_section(spath, data, "targets", TARGET_KEYS, False, sources),
        sources=sources,
    )
