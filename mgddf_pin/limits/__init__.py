"""Limits of the control step: objects that each contribute a velocity box (see ``base``)."""

from .base import BoxLimit
from .gesture import GestureLimit
from .velocity import VelocityLimit

__all__ = ["BoxLimit", "GestureLimit", "VelocityLimit"]
