"""The registry: the one list of the controllers the service offers, in their order.

Everything else asks it: the request schema (names, sections, defaults, what mpc.reference may
name), the pipeline (building each), the budget, the answer's metrics, the exports, the study
and the viewer. Adding a controller is a plugin module (service/controllers/base.py) and one
line in PLUGINS. A deployment, or a test, may add or remove plugins without editing this file:
MECAPLAN_PLUGINS names modules (comma-separated) imported once the registry exists, each of
which calls REGISTRY.register or REGISTRY.unregister; spawned workers inherit the variable, so
every process of the service sees the same registry.
"""

from __future__ import annotations

import importlib
import os

from service.controllers.base import ControllerPlugin
from service.controllers.decomposition import DecompositionPlugin
from service.controllers.direct import DirectPlugin
from service.controllers.mpc import MpcPlugin
from service.controllers.optimal import OptimalPlugin

PLUGINS = (DecompositionPlugin(), DirectPlugin(), MpcPlugin(), OptimalPlugin())
PLUGINS_ENV = "MECAPLAN_PLUGINS"


class Registry:
    """Plugins by name, in registration order."""

    def __init__(self, plugins: tuple[ControllerPlugin, ...]):
        self._plugins = {plugin.name: plugin for plugin in plugins}

    def register(self, plugin: ControllerPlugin) -> None:
        if plugin.name in self._plugins:
            raise ValueError(f"a controller named {plugin.name!r} is registered already")
        self._plugins[plugin.name] = plugin

    def unregister(self, name: str) -> None:
        del self._plugins[name]

    def get(self, name: str) -> ControllerPlugin:
        return self._plugins[name]

    def __iter__(self):
        return iter(self._plugins.values())

    def names(self) -> tuple[str, ...]:
        return tuple(self._plugins)

    def defaults(self) -> tuple[str, ...]:
        """What a request runs when it names no controllers."""
        return tuple(p.name for p in self if p.default)

    def trackable(self) -> tuple[str, ...]:
        """What another controller (the MPC) may track; the first is the default."""
        return tuple(p.name for p in self if p.trackable)

    def study_reference(self) -> str | None:
        """The controller a study compares every other one with."""
        return next((p.name for p in self if p.study_reference), None)


REGISTRY = Registry(PLUGINS)
for module in filter(None, os.environ.get(PLUGINS_ENV, "").split(",")):
    importlib.import_module(module.strip())
