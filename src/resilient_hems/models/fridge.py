"""Refrigerator thermal model, paper section II-C (grey-box model of Costanzo et al. 2013).

Continuous time ``C dT/dt = (T_house - T)/R - u Q``, with ``Q = COP * P_rated``, discretised
exactly under zero-order hold exactly as the paper writes A, B and D.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from resilient_hems.config import FridgeConfig


@dataclass(frozen=True)
class FridgeDynamics:
    """``T(k+1) = a T(k) + b_on_c u(k) + d T_house(k)`` for one step of ``step_s`` seconds.

    ``b_on_c`` is the paper's ``B * Q_fr`` [degC per step with the compressor on, negative].
    """

    a: float
    b_on_c: float
    d: float
    energy_on_wh: float  # electrical energy of one step with the compressor on [Wh]


def fridge_dynamics(p: FridgeConfig, step_s: float) -> FridgeDynamics:
    r"""The paper's discrete model.

    .. math:: A = e^{A_c \Delta t},\; B = \frac{A - 1}{A_c} B_c,\; D = \frac{A - 1}{A_c} D_c,
              \quad A_c = -\frac{1}{C R},\; B_c = -\frac{1}{C},\; D_c = \frac{1}{C R}
    """
    a_c = -1.0 / (p.capacitance_j_per_c * p.resistance_c_per_w)
    a = math.exp(a_c * step_s)
    integral = (a - 1.0) / a_c
    b = integral * (-1.0 / p.capacitance_j_per_c)
    d = integral / (p.capacitance_j_per_c * p.resistance_c_per_w)
    q_w = p.cop * p.rated_power_w
    return FridgeDynamics(a=a, b_on_c=b * q_w, d=d, energy_on_wh=p.rated_power_w * step_s / 3600)


def next_temperature_c(
    t_fr_c: np.ndarray | float,
    on: np.ndarray | float,
    t_house_c: np.ndarray | float,
    dyn: FridgeDynamics,
) -> np.ndarray | float:
    """Fridge temperature one step later [degC]."""
    return dyn.a * t_fr_c + dyn.b_on_c * on + dyn.d * t_house_c
