"""Shared set-ups for the tests: the paper example and a varying-lambda Dirichlet case.

The paper's printed B and eta miss (Bs) and (qptya) by rounding, so building these scenarios
warns (DesignWarning); pyproject's pytest filterwarnings keeps that out of the test output.
"""
import numpy as np

from pbetc_core import Plant, Scenario, Strategy, design_triggers, load_config

# A spatially varying lambda(x) with Dirichlet at x = 0 (chosen so that tau ~ 4 dt at dt = 0.5 ms).
VARYING = dict(eps=0.2, lam="0.5 + 0.25*sin(pi*x)", q=2.5, theta1=0, theta2=1, nodes=201)
VARYING_DT, VARYING_H = 0.0005, 0.004


def paper_config(strategy="p-cetc", c=1.0, robust=False):
    return load_config(None).override(**{"trigger.strategy": strategy, "trigger.c": c, "trigger.robust": robust})


def paper_design(strategy="p-cetc", c=1.0):
    return paper_config(strategy, c).design().check()


def paper_scenario(strategy="p-cetc", c=1.0, robust=False, **kw):
    return paper_config(strategy, c, robust).scenario(**kw)


def varying_design(strategy, c):
    return design_triggers(Plant.from_spec(**VARYING), strategy=strategy, c=c, h=VARYING_H).check()


def varying_scenario(strategy, c, robust=False, sensor_period=VARYING_DT):
    design = varying_design(strategy, c)
    return Scenario(design, varying_u0(design.plant), Strategy.parse(strategy, robust), c, VARYING_DT, sensor_period)


def varying_u0(plant):
    x = plant.grid.x
    return 10 * np.sin(np.pi * x) * x
