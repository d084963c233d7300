"""Configuration in the ROS 2 parameter-file form, shared by the CLI and the ROS nodes::

  /**:
    ros__parameters:
      plant:   {eps: 0.1, lambda: "0.25", q: 2.0, theta1: 1, theta2: 0, u0: "10*x**2*(x-1)**2", nodes: 201, dt: 0.001}
      trigger: {strategy: p-cetc, c: 1.0, gamma: 1.0, sigma: 0.9, kappa: 5.0, B: 3308.7, eta: 0.0383, m0: 1.0e-4,
                h: 0.01}

Nested keys are the dotted ROS parameter names (``plant.eps``, ``trigger.c``).
The paper's Section 4 example is the default; omitted ``B``/``eta`` are designed.

In Python, keywords name the same parameters without their section (``lam`` for
``plant.lambda``, a Python keyword); ``None`` for ``B``, ``eta`` or ``kappa`` asks for the
designed value (see :func:`~pbetc_core.design.design_triggers`)::

    Config(strategy="p-petc", c=0.5, B=None, eta=None)   # the paper's plant, designed B and eta
    Config().override(**{"trigger.c": 0.5})              # dotted names work too

Output feedback (docs/observer.md): ``trigger.feedback: output`` runs the trigger and the control law on
a boundary observer's estimate; its keys are in :data:`OUTPUT_DEFAULTS` (``observer.*``), present in a
config only when set.
"""
from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .design import TriggerDesign, design_triggers
from .errors import ConfigError, ParameterError
from .expr import profile_on_grid
from .kernels import Kernels
from .model import Plant
from .scenario import Scenario, default_sensor_period
from .strategy import STRATEGIES, Strategy

__all__ = ["ConfigError", "Config", "PAPER_EXAMPLE", "DESIGNABLE", "PARAMETERS", "OUTPUT_DEFAULTS", "FEEDBACK",
           "load_config", "flatten"]


PAPER_EXAMPLE: dict[str, Any] = {
    "plant.eps": 0.1, "plant.lambda": "0.25", "plant.q": 2.0, "plant.theta1": 1, "plant.theta2": 0,
    "plant.u0": "10*x**2*(x-1)**2", "plant.nodes": 201, "plant.dt": 0.001,
    "trigger.strategy": "p-cetc", "trigger.c": 1.0, "trigger.gamma": 1.0, "trigger.sigma": 0.9,
    "trigger.kappa": 5.0, "trigger.B": 3308.7, "trigger.eta": 0.0383, "trigger.m0": 1.0e-4,
    "trigger.h": 0.01, "trigger.robust": False,
}
"""Section 4 of the paper; B = 3308.7 and eta = 0.0383 as printed (rounded)."""

FEEDBACK = ("state", "output")
"""``trigger.feedback``: the trigger and (etcla) see the profile (the paper) or the observer's estimate."""

OUTPUT_DEFAULTS: dict[str, Any] = {
    "trigger.feedback": "state",
    "observer.rate": 0.2, "observer.split": 3.2, "observer.measurement_period": 0.0, "observer.u0": "0",
    "observer.sensing": "anti-collocated", "observer.B": None, "observer.eta": None, "observer.h": None,
    "observer.corner": "auto",
}
"""Output-feedback keys and their defaults: the observer's design rate nu >= 0, the Young split s > 3 of the
output-injection term in (ghm) (4: equal; smaller s: a larger tau, a larger beta3; 3.2 keeps tau >= 10 ms,
the paper's h, on the paper's example, docs/observer.md), the measurement period
(0: plant.dt), the initial estimate, the sensor placement, and B, eta, h of the output-feedback trigger
(None: designed, as trigger.B and trigger.eta; h: the largest multiple of the measurement period <= tau),
and the observer kernel's zero corner (auto, P00, P11: pbetc_core.observer_kernels.CORNERS)."""

_TYPES: dict[str, type | tuple[type, ...]] = {
    "plant.eps": float, "plant.lambda": (float, str, list), "plant.q": float, "plant.theta1": int,
    "plant.theta2": int, "plant.u0": (float, str, list), "plant.nodes": int, "plant.dt": float,
    "trigger.strategy": str, "trigger.c": float, "trigger.gamma": float, "trigger.sigma": float,
    "trigger.kappa": (float, type(None)), "trigger.B": (float, type(None)), "trigger.eta": (float, type(None)),
    "trigger.m0": float, "trigger.h": float, "trigger.robust": bool,
    "trigger.feedback": str, "observer.rate": float, "observer.split": float, "observer.measurement_period": float,
    "observer.u0": (float, str, list), "observer.sensing": str, "observer.B": (float, type(None)),
    "observer.eta": (float, type(None)), "observer.h": (float, type(None)), "observer.corner": str,
}
_SECTIONS = ("plant", "trigger", "observer")
DESIGNABLE = ("trigger.B", "trigger.eta", "trigger.kappa")
"""Parameters that ``None`` leaves to the design (B = 1.01 B_min, eta = 2b/B, kappa = 5; see design_triggers)."""
PARAMETERS: dict[str, str] = {**{name.split(".", 1)[1]: name for name in _TYPES if not name.startswith("observer.")},
                               **{name.replace(".", "_"): name for name in _TYPES if name.startswith("observer.")},
                               "lam": "plant.lambda"}
"""Keyword name -> dotted name: ``c`` is ``trigger.c``, ``lam`` is ``plant.lambda`` (``lambda`` is a Python keyword),
``observer_rate`` is ``observer.rate`` (the observer's B, eta, h and u0 are not the trigger's and the plant's)."""


def _dotted(name: str) -> str:
    """The dotted name of a keyword or dotted parameter name; ConfigError naming the known ones otherwise."""
    if name in _TYPES:
        return name
    if name in PARAMETERS:
        return PARAMETERS[name]
    raise ConfigError(f"unknown parameter {name!r}; known: {', '.join(PARAMETERS)} (or their dotted names)")


def flatten(tree: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested dicts to dotted keys, as ROS 2 does for parameter files."""
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def _coerce(name: str, value: Any) -> Any:
    kinds = _TYPES[name]
    kinds = kinds if isinstance(kinds, tuple) else (kinds,)
    if value is None and type(None) in kinds:
        return None
    if bool in kinds:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{name} must be true or false, got {value!r}")
    if isinstance(value, bool):
        raise ConfigError(f"{name} must be a number, got {value!r}")
    if int in kinds and not isinstance(value, bool):
        if isinstance(value, int) or (isinstance(value, float) and value.is_integer()):
            return int(value)
        raise ConfigError(f"{name} must be an integer, got {value!r}")
    if float in kinds and isinstance(value, (int, float)):
        return float(value)
    if str in kinds and isinstance(value, str):
        return value
    if list in kinds and isinstance(value, list):
        return value
    wanted = " or ".join(k.__name__ for k in kinds if k is not type(None))
    raise ConfigError(f"{name} must be {wanted}, got {value!r}")


@dataclass(init=False)
class Config:
    """Validated parameter values (dotted names) and builders for the model objects.

    ``Config()`` is the paper's example; keywords override it (:meth:`override`):
    ``Config(strategy="r-stc", c=0, sigma=0.5)``.
    """

    values: dict[str, Any]
    source: str

    def __init__(self, values: Mapping[str, Any] | None = None, source: str | None = None, **params: Any) -> None:
        self.values = dict(PAPER_EXAMPLE if values is None else values)
        self.source = source or ("built-in paper example" if values is None else "given values")
        if params:
            self.values = self.override(**params).values

    def __getitem__(self, name: str) -> Any:
        key = _dotted(name)
        return self.values[key] if key in self.values else OUTPUT_DEFAULTS[key]

    def override(self, **params: Any) -> Config:
        """A copy with the given values, by keyword (``c=0.5``) or dotted name (``**{"trigger.c": 0.5}``).

        ``None`` for ``B``, ``eta`` or ``kappa`` (:data:`DESIGNABLE`) asks for the designed value; for any
        other parameter it keeps the current one (an option that was not given). A ``-robust`` suffix of
        ``strategy`` sets ``robust``. Unknown names and mistyped values raise :class:`ConfigError`.
        """
        new = copy.deepcopy(self)
        given = {_dotted(name): value for name, value in params.items()}
        strategy = given.pop("trigger.strategy", None)
        if strategy is not None:
            try:
                parsed = Strategy.parse(_coerce("trigger.strategy", str(strategy)))
            except ParameterError as exc:
                raise ConfigError(f"trigger.strategy: {exc}") from None
            new.values["trigger.strategy"] = parsed.name
            if parsed.robust:
                new.values["trigger.robust"] = True
        for name, value in given.items():
            if value is not None or name in DESIGNABLE:
                new.values[name] = _coerce(name, value)
        return new

    @property
    def strategy(self) -> Strategy:
        """``trigger.strategy`` with ``trigger.robust``, parsed once."""
        name = self.values["trigger.strategy"]
        if name not in STRATEGIES:
            raise ConfigError(f"trigger.strategy must be one of {', '.join(STRATEGIES)}, got {name!r}")
        return Strategy.parse(name, robust=bool(self.values["trigger.robust"]))

    @property
    def feedback(self) -> str:
        """``trigger.feedback``: "state" (the paper) or "output" (the observer's estimate)."""
        value = self["trigger.feedback"]
        if value not in FEEDBACK:
            raise ConfigError(f"trigger.feedback must be one of {', '.join(FEEDBACK)}, got {value!r}")
        return str(value)

    @property
    def effective_c(self) -> float:
        """The trigger's c, which is 0 for the regular r-* strategies (Remark 5)."""
        return self.strategy.effective_c(self.values["trigger.c"])

    def plant(self) -> Plant:
        v = self.values
        return Plant.from_spec(v["plant.eps"], v["plant.lambda"], v["plant.q"], v["plant.theta1"],
                               v["plant.theta2"], v["plant.nodes"])

    def initial_profile(self, plant: Plant | None = None) -> np.ndarray:
        plant = plant or self.plant()
        return profile_on_grid(self.values["plant.u0"], plant.grid.x, "plant.u0")

    def design(self, plant: Plant | None = None, *, kernels: Kernels | None = None) -> TriggerDesign:
        """The Section 3.2.1 design for this config's strategy and c, with every condition (not yet checked)."""
        v = self.values
        return design_triggers(
            plant or self.plant(), gamma=v["trigger.gamma"], sigma=v["trigger.sigma"], kappa=v["trigger.kappa"],
            B=v["trigger.B"], eta=v["trigger.eta"], m0=v["trigger.m0"], h=v["trigger.h"], strategy=self.strategy,
            c=self.effective_c, kernels=kernels)

    def scenario(self, *, sensor_period: float | None = None, coarse: bool = False,
                 allow_violations: bool = False, plant: Plant | None = None,
                 design: TriggerDesign | None = None) -> Scenario:
        """The run this config describes; the design is checked here (:meth:`TriggerDesign.check`).

        ``sensor_period`` None: dt, or with ``coarse`` the coarsest period the strategy allows (h for PETC).
        ``plant`` / ``design``: this config's, computed before (a sweep worker reuses them across cells).
        """
        plant = plant or (design.plant if design is not None else self.plant())
        design = design or self.design(plant)
        dt = float(self.values["plant.dt"])
        period = default_sensor_period(self.strategy, dt, design.h, coarse) if sensor_period is None \
            else float(sensor_period)
        return Scenario.from_design(design, self.initial_profile(plant), dt, period, allow_violations)

    def to_yaml(self) -> str:
        tree: dict[str, dict[str, Any]] = {}
        for name, value in self.values.items():
            section, key = name.split(".", 1)
            tree.setdefault(section, {})[key] = value
        import yaml

        return yaml.safe_dump({"/**": {"ros__parameters": tree}}, sort_keys=False)

    @classmethod
    def from_yaml(cls, text: str, source: str = "YAML text") -> Config:
        """Parse a ROS 2 parameter file's text; unknown plant/trigger keys are errors."""
        import yaml

        try:
            doc = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise ConfigError(f"config {source} is not valid YAML: {exc}") from None
        if not isinstance(doc, dict):
            raise ConfigError(f"config {source} must be a mapping in ROS 2 parameter-file form "
                              "(/**: ros__parameters: ...)")
        params: dict[str, Any] = {}
        for node, body in doc.items():
            if not isinstance(body, dict) or not isinstance(body.get("ros__parameters"), dict):
                raise ConfigError(f"config {source}: entry {node!r} has no 'ros__parameters' mapping")
            params.update(flatten(body["ros__parameters"]))
        values = dict(PAPER_EXAMPLE)
        for name, value in params.items():
            section = name.split(".", 1)[0]
            if section not in _SECTIONS:
                continue  # parameters of other consumers (e.g. ROS node settings)
            if name not in _TYPES:
                known = ", ".join(k for k in _TYPES if k.startswith(section + "."))
                raise ConfigError(f"config {source}: unknown parameter {name!r}; known: {known}")
            values[name] = _coerce(name, value)
        for optional in ("trigger.B", "trigger.eta"):
            if optional not in params:
                values[optional] = None  # designed (see design_triggers)
        return cls(values, source)


def load_config(path: str | Path | None) -> Config:
    """Read a parameter file; ``None`` gives the paper example. Unknown plant/trigger keys are errors."""
    if path is None:
        return Config()
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"cannot read config {path}: {exc.strerror}") from None
    return Config.from_yaml(text, str(path))
