"""Textbook inverse kinematics in the service: no options, the legs at the diamond limit."""

from __future__ import annotations

from planners.control.direct import DirectController
from service.controllers.base import ControllerPlugin


class DirectPlugin(ControllerPlugin):
    name = DirectController.name
    default = True
    trackable = True
    color = "#1b9e77"
    export_help = DirectController.name

    def build(self, request, robot, registry):
        return DirectController()
