"""Shared set-ups for the tests: the paper example and a varying-lambda Dirichlet case."""
import warnings

import numpy as np
from pbetc_core import Plant, design_triggers, load_config
from pbetc_core.design import DesignWarning

# A spatially varying lambda(x) with Dirichlet at x = 0 (chosen so that tau ~ 4 dt at dt = 0.5 ms).
VARYING = dict(eps=0.2, lam="0.5 + 0.25*sin(pi*x)", q=2.5, theta1=0, theta2=1, nodes=201)
VARYING_DT, VARYING_H = 0.0005, 0.004


def paper_design(strategy="p-cetc", c=1.0, **kw):
    cfg = load_config(None).override(**{"trigger.strategy": strategy, "trigger.c": c})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DesignWarning)
        return cfg.design(**kw)


def varying_design(strategy, c):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DesignWarning)
        return design_triggers(Plant.from_spec(**VARYING), strategy=strategy, c=c, h=VARYING_H)


def varying_u0(plant):
    x = plant.grid.x
    return 10 * np.sin(np.pi * x) * x
