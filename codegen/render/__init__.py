"""Render: the plan as plain data (:mod:`.context`) and the render jobs through one strict Jinja
environment (:mod:`.jobs`). No arithmetic here."""

from .jobs import RenderJob, core_jobs, environment, render, write

__all__ = ["RenderJob", "core_jobs", "environment", "render", "write"]
