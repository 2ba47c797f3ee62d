"""A controller with a bug, registered by naming this module in MECAPLAN_PLUGINS.

`faulty` raises, in the worker, an error no layer expects (a KeyError) whenever it is asked
for a motion: the request is answered 500 INTERNAL_ERROR and the worker's traceback is logged
with the request id (tests/test_edge_http.py). Nothing outside this file names it.
"""

from __future__ import annotations

from dataclasses import dataclass

from service.controllers.base import ControllerPlugin
from service.controllers.registry import REGISTRY

NAME = "faulty"


@dataclass(frozen=True)
class FaultyController:
    name = NAME

    def motion(self, path, robot, world, goal=None):
        return {}["the key a faulty controller looks up"]


class FaultyPlugin(ControllerPlugin):
    name = NAME
    export_help = NAME

    def build(self, request, robot, registry):
        return FaultyController()


REGISTRY.register(FaultyPlugin())
