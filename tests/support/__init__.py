"""Helpers the tests share, out of the conftest files (they hold fixtures and hooks only)."""
