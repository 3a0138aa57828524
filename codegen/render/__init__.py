"""Render: the plan as plain data (:mod:`.context`) and the render jobs through one strict Jinja
environment (:mod:`.jobs`). No arithmetic here."""

from .jobs import RenderError, RenderJob, core_jobs, environment, render, write

__all__ = ["RenderError", "RenderJob", "core_jobs", "environment", "render", "write"]
