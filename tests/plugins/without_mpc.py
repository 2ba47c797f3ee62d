"""Takes the MPC out of the registry (named in MECAPLAN_PLUGINS): the service runs without it."""

from service.controllers.registry import REGISTRY

REGISTRY.unregister("mpc")
