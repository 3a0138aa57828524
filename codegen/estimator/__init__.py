"""Estimator: the attitude EKF's design from the spec (:mod:`.ekf`, with its one steady-state
solution) and its double-precision reference (:mod:`.reference`)."""

from .ekf import NX, EkfDesign, SteadyState, design_ekf, steady_state, wrap_pi
from .reference import Ekf

__all__ = ["NX", "Ekf", "EkfDesign", "SteadyState", "design_ekf", "steady_state", "wrap_pi"]
