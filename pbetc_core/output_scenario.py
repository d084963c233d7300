"""One output-feedback run as a value: the checked design, the plant's and the observer's initial profiles,
the trigger and the measurement period.

The measurement period plays the sensor period's part (:class:`pbetc_core.scenario.Scenario` checks it
by the same rule: a positive multiple of dt; for PETC a divisor of h): the controller takes y and the
trigger decides only at measurement instants. Built from a :class:`~pbetc_core.config.Config` by
:func:`output_scenario` (``observer.*`` keys, docs/observer.md).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .config import Config
from .expr import profile_on_grid
from .model import Plant, PlantModel
from .output_design import OutputFeedbackDesign, design_output_feedback
from .output_feedback import OutputFeedbackController
from .scenario import Scenario
from .validation import require

__all__ = ["OutputScenario", "output_design", "output_scenario", "measurement_period_of"]


@dataclass(frozen=True, eq=False)
class OutputScenario:
    """Everything an output-feedback run needs besides its horizon.

    ``scenario`` carries the trigger's design (``design.trigger``), the plant's u0, the strategy, c, dt
    and the measurement period (as its sensor period); ``u_hat0`` is the observer's initial estimate.
    """

    design: OutputFeedbackDesign
    scenario: Scenario
    u_hat0: np.ndarray = field(repr=False)

    def __post_init__(self) -> None:
        require(self.scenario.design is self.design.trigger, "output scenario: the scenario runs the design's trigger")
        u_hat0 = np.array(self.u_hat0, dtype=float)
        require(u_hat0.shape == self.scenario.u0.shape and bool(np.all(np.isfinite(u_hat0))),
                "observer.u0: one finite value per grid node", nodes=self.scenario.u0.shape, got=u_hat0.shape)
        if self.design.plant.theta2:
            u_hat0[0] = 0.0
        u_hat0.setflags(write=False)
        object.__setattr__(self, "u_hat0", u_hat0)

    @property
    def measurement_period(self) -> float:
        return self.scenario.sensor_period

    def controller(self, model: PlantModel | None = None) -> OutputFeedbackController:
        """A fresh controller (observer, chi, trigger) for this run."""
        sc = self.scenario
        model = model or PlantModel(self.design.plant, sc.dt)
        return OutputFeedbackController(self.design, sc.strategy, sc.c, sc.strategy.robust, model, self.u_hat0)


def measurement_period_of(cfg: Config, measurement_period: float | None = None) -> float:
    """``measurement_period`` if given, else ``observer.measurement_period`` (0: plant.dt)."""
    value = cfg["observer.measurement_period"] if measurement_period is None else measurement_period
    require(value is not None and float(value) >= 0, "observer.measurement_period >= 0 (0: plant.dt)",
            measurement_period=value)
    return float(value) if float(value) > 0 else float(cfg["plant.dt"])


def output_design(cfg: Config, plant: Plant | None = None, measurement_period: float | None = None
                  ) -> OutputFeedbackDesign:
    """The output-feedback design for this config's strategy and c (not yet checked).

    Shared with state feedback: trigger.gamma, sigma, kappa, m0, c; its own: observer.B, observer.eta,
    observer.h (None: designed), observer.rate, observer.split, observer.sensing, observer.corner.
    """
    v = cfg
    return design_output_feedback(
        plant or cfg.plant(), rate=v["observer.rate"], split=v["observer.split"], gamma=v["trigger.gamma"],
        sigma=v["trigger.sigma"], kappa=v["trigger.kappa"], B=v["observer.B"], eta=v["observer.eta"],
        m0=v["trigger.m0"], h=v["observer.h"], measurement_period=measurement_period_of(cfg, measurement_period),
        strategy=cfg.strategy, c=cfg.effective_c, sensing=v["observer.sensing"], corner=v["observer.corner"])


def output_scenario(cfg: Config, *, measurement_period: float | None = None, allow_violations: bool = False,
                    plant: Plant | None = None) -> OutputScenario:
    """The output-feedback run this config describes; the design is checked here."""
    plant = plant or cfg.plant()
    period = measurement_period_of(cfg, measurement_period)
    design = output_design(cfg, plant, period)
    scenario = Scenario(design.trigger, cfg.initial_profile(plant), cfg.strategy, cfg.effective_c,
                        float(cfg["plant.dt"]), period, allow_violations)
    u_hat0 = profile_on_grid(cfg["observer.u0"], plant.grid.x, "observer.u0")
    return OutputScenario(design, scenario, u_hat0)
