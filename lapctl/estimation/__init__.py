"""Estimation of the tracked image point: Kalman filter, virtual point, depth."""

from lapctl.estimation.kalman import ImagePointFilter
from lapctl.estimation.tips import TipState, TipTracker
from lapctl.estimation.virtual_point import WeightedPoint, virtual_point

__all__ = ["ImagePointFilter", "TipState", "TipTracker", "WeightedPoint", "virtual_point"]
