"""The HTTP API: one router per resource, collected in api/main.py."""
