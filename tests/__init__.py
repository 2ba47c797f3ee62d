"""A package, so that the tests import their shared helpers as tests.support.X. Importing it
(before any test module, so before numpy loads) sets what the service's workers are started with
(service/planning/arithmetic.py), so the suite's own process does the workers' arithmetic."""

import os

from service.planning.arithmetic import child_environment

os.environ.update(child_environment())
