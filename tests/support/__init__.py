"""Helpers the tests share, imported by name (conftest.py holds only fixtures)."""
