"""pbetc_core: plant, kernels, trigger design, triggers and simulation of the paper (numpy/scipy only)."""
from .config import Config, ConfigError, load_config
from .design import Condition, DesignWarning, TriggerDesign, design_triggers
from .kernels import Kernels, closed_form_kernels, kernels_for, numerical_kernels
from .lyapunov import PerformanceState, PerformanceTracker, ProfileFunctionals, Samples
from .model import Grid, Plant, PlantModel
from .scenario import Scenario
from .simulate import SimulationResult, simulate
from .strategy import STRATEGIES, Family, Strategy
from .triggers import EventTrigger, PerformanceBarrierCETC, PerformanceBarrierPETC, PerformanceBarrierSTC, make_trigger
from .validation import ParameterError

__all__ = [
    "Config", "ConfigError", "load_config", "Condition", "DesignWarning", "TriggerDesign", "design_triggers",
    "Kernels", "closed_form_kernels", "kernels_for", "numerical_kernels", "PerformanceState", "PerformanceTracker",
    "ProfileFunctionals", "Samples", "Grid", "Plant", "PlantModel", "Scenario", "SimulationResult", "simulate",
    "STRATEGIES", "Family", "Strategy", "EventTrigger", "PerformanceBarrierCETC", "PerformanceBarrierPETC",
    "PerformanceBarrierSTC", "make_trigger", "ParameterError",
]
__version__ = "0.1.0"
