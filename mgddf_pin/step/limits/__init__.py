"""Limits of the control step: objects that each contribute a velocity box (see ``base``)."""

from .acceleration import AccelerationLimit
from .base import BoxLimit, RowLimit
from .gesture import GestureLimit
from .velocity import VelocityLimit

__all__ = ["AccelerationLimit", "BoxLimit", "GestureLimit", "RowLimit", "VelocityLimit"]
