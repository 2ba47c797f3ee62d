"""A package, so that the tests import their shared helpers as tests.support.X."""
