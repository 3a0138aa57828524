"""Jinja2 templates of the generated flight-controller C (package data)."""
