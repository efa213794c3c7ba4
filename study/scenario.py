"""What is simulated, apart from the plant and the gains: one validated :class:`Scenario`.

SPEC sections 3, 5 and 6: the controller structure (``variant``), the backlash
model, its size and the reading of that size (``play``), the horizon and the
step amplitude ``r0``. Every engine, the optimisers, the campaigns and the
report take a Scenario; its constructor is the one place where these inputs
are checked.

Example
-------
>>> import study
>>> model = study.load_model()
>>> sc = Scenario.from_model(model, variant="parallel", backlash_deg=2.0)
>>> sc.variant, sc.backlash_model, round(sc.alpha, 6)
('parallel', 'physical', 0.017453)
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import cached_property, lru_cache

from .errors import StudyError
from .model_spec import BACKLASH_MODELS

VARIANTS = ("series", "parallel", "feedback", "pi")
PLAY_READINGS = ("total", "half")
LIMIT_CYCLE_HORIZON_S, LIMIT_CYCLE_WINDOW_S = 30.0, 10.0  # the limit-cycle test: a long run, measured at its end
# the step amplitudes accepted, rad/s: 1e6 rad/s is about ten million rpm; the squared-error metrics overflow
# near 1e154 and the mode maps' series near 1e300, so the range is a property of the tool, not of drives
R0_RANGE_RAD_S = (1e-6, 1e6)
LOAD_STEP_TIME_S = 2.5  # default time of a load step: the middle of the paper's 5 s horizon
MAX_HORIZON_S = 1e5  # 10^8 steps of 1 ms: minutes of compute for one gain set; beyond, a typo is likelier


def check_number(name: str, value, positive: bool = False, signed: bool = False) -> float:
    """A finite number, ``>= 0`` (``> 0`` when ``positive``, any sign when ``signed``); a one-line StudyError otherwise."""
    if isinstance(value, bool):
        raise StudyError(f"{name} must be a number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise StudyError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise StudyError(f"{name} must be finite, got {value}")
    if positive and v <= 0:
        raise StudyError(f"{name} must be > 0, got {value}")
    if v < 0 and not signed:
        raise StudyError(f"{name} must be >= 0, got {value}")
    return v


def check_r0(r0: float) -> None:
    """The step amplitude within :data:`R0_RANGE_RAD_S`; a one-line StudyError otherwise."""
    lo, hi = R0_RANGE_RAD_S
    if not lo <= r0 <= hi:
        raise StudyError(f"r0 = {r0:g} rad/s is outside the accepted range {lo:g} to {hi:g} rad/s; "
                         "change --r0 (or r0 in the model file)")


def check_choice(name: str, value, choices) -> str:
    if value not in choices:
        raise StudyError(f"unknown {name} {value!r}; use one of {', '.join(choices)}")
    return value


def alpha_rad(backlash_deg: float, play: str = "total") -> float:
    """Half the play ``alpha`` in rad: ``total`` reads ``backlash_deg`` as the total play (SPEC section 3)."""
    check_choice("play reading", play, PLAY_READINGS)
    deg = backlash_deg / 2 if play == "total" else backlash_deg
    return math.radians(deg)


@dataclass(frozen=True)
class Scenario:
    """One simulation setting, everything but the plant and the gains; validated on construction.

    Attributes
    ----------
    variant : {'pi', 'parallel', 'feedback', 'series'}
        Controller structure (SPEC section 5).
    backlash_model : {'none', 'deadzone', 'physical'}
        SPEC section 3.
    backlash_deg : float
        Backlash size, degrees (>= 0).
    play : {'total', 'half'}
        Reading of ``backlash_deg``: the total play (``alpha = deg/2``) or half of it.
    horizon : float
        Simulated time, s (0 < horizon <= :data:`MAX_HORIZON_S`).
    r0 : float
        Step amplitude of the speed reference, rad/s (> 0).
    load_step_nm : float
        A load torque step, N m, opposing the motion when positive (SPEC section 9); 0 (the default) is off,
        and every result is then that of the paper's scenario.
    load_step_time_s : float
        When the load torque is applied, s (0 <= time < horizon; the exact engine needs a multiple of its step).
    """

    variant: str = "pi"
    backlash_model: str = "physical"
    backlash_deg: float = 1.0
    play: str = "total"
    horizon: float = 5.0
    r0: float = 1.0
    load_step_nm: float = 0.0
    load_step_time_s: float = LOAD_STEP_TIME_S

    def __post_init__(self):
        check_choice("variant", self.variant, VARIANTS)
        check_choice("backlash model", self.backlash_model, BACKLASH_MODELS)
        check_choice("play reading", self.play, PLAY_READINGS)
        set_ = object.__setattr__  # frozen: normalise the numbers once, here
        set_(self, "backlash_deg", check_number("backlash_deg", self.backlash_deg))
        set_(self, "horizon", check_number("horizon", self.horizon, positive=True))
        set_(self, "r0", check_number("r0", self.r0, positive=True))
        check_r0(self.r0)
        if self.horizon > MAX_HORIZON_S:
            raise StudyError(f"horizon {self.horizon:g} s is above the limit of {MAX_HORIZON_S:g} s; shorten --horizon")
        set_(self, "load_step_nm", check_number("load step", self.load_step_nm, signed=True))
        set_(self, "load_step_time_s", check_number("load step time", self.load_step_time_s))
        if self.has_load_step and self.load_step_time_s >= self.horizon:
            raise StudyError(f"the load step at {self.load_step_time_s:g} s is not inside the horizon of "
                             f"{self.horizon:g} s; set --load-step-time below --horizon")

    @classmethod
    def from_model(cls, model, **overrides) -> Scenario:
        """The model file's defaults (backlash, horizon, r0), with the given keyword overrides (None: default)."""
        kw = dict(backlash_model=model.backlash_model, backlash_deg=model.backlash_deg, horizon=model.horizon,
                  r0=model.r0)
        unknown = overrides.keys() - SCENARIO_FIELDS
        if unknown:
            raise StudyError(f"unknown scenario setting(s) {sorted(unknown)}")
        kw.update({k: v for k, v in overrides.items() if v is not None})
        if cls is not Scenario:
            return cls(**kw)
        try:  # simulate() builds one a call: the same settings give the same (frozen, validated) scenario
            names = tuple(sorted(kw))
            return _scenario(names, *(kw[k] for k in names))
        except TypeError:  # a setting that cannot be hashed (a list, say): validated afresh, and refused there
            return cls(**kw)

    def replace(self, **changes) -> Scenario:
        return dataclasses.replace(self, **changes)

    @cached_property  # a scenario is frozen; simulate() asks for these several times a call
    def alpha(self) -> float:
        """Half the play, rad (0 for the ``none`` model)."""
        return 0.0 if self.backlash_model == "none" else alpha_rad(self.backlash_deg, self.play)

    @property
    def has_load_step(self) -> bool:
        return self.load_step_nm != 0.0

    @cached_property
    def dynamics(self) -> str:
        """The backlash model simulated: a play of zero is the rigid gear (``none``), not chattering on an edge."""
        return self.backlash_model if self.alpha > 0 else "none"

    def as_dict(self) -> dict:
        """The SPEC section 8 keys of the scenario (``horizon_s``, ``alpha_rad``, ...)."""
        return {"variant": self.variant, "backlash_model": self.backlash_model, "backlash_deg": self.backlash_deg,
                "play": self.play, "alpha_rad": self.alpha, "horizon_s": self.horizon, "r0": self.r0,
                **({"load_step_nm": self.load_step_nm, "load_step_time_s": self.load_step_time_s} if self.has_load_step
                   else {})}


SCENARIO_FIELDS = frozenset(f.name for f in dataclasses.fields(Scenario))


@lru_cache(maxsize=256, typed=True)
def _scenario(names: tuple, *values) -> Scenario:
    """:class:`Scenario` of the settings ``names``, ``values``, cached; typed, so that ``True`` and ``1`` (one
    refused, the other taken) are kept apart."""
    return Scenario(**dict(zip(names, values)))
