"""The quadruped's locomotion controller (its on-board "firmware"); see controller.py."""

from .controller import (DOCK_TRAY_HEIGHT, LIE_HEIGHT, STAND_HEIGHT, BodyCommand,
                         LocomotionController)

__all__ = ["LocomotionController", "BodyCommand", "DOCK_TRAY_HEIGHT", "LIE_HEIGHT", "STAND_HEIGHT"]
