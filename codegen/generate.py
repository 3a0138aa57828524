"""The whole path from a spec to C, in order: spec -> design -> quantise -> context -> render -> write."""

import json

from .design import design
from .errors import LqigdgError
from .estimator import design_ekf
from .fixedpoint import quantize
from .render import core_jobs, render, write
from .render.context import build_context
from .spec import load_spec

__all__ = ["generate", "generate_files"]


def generate_files(spec, numeric="fixed", prefix=None, controller="game", *, warn=None, strict=False):
    """``{relative path: text}`` of the generated core (nothing written).

    Each scenario criterion the design's loop that flies may miss
    (:func:`~codegen.design.predict.shortfalls`) goes to ``warn(text)``, or, when ``strict``,
    stops the generation.

    Raises
    ------
    InfeasibleDesignError, QuantizationError
        No code is produced for an infeasible or unrepresentable design.
    PredictedFailureError
        ``strict``, and a criterion may be missed: nothing is produced.
    """
    if prefix is not None and not (prefix.isidentifier() and prefix.islower() and prefix.isascii()):
        raise LqigdgError(f"--prefix: must be a lower-case C identifier, got {prefix!r}")
    d = design(spec).require_feasible()
    if warn is not None or strict:
        from .design.predict import report_shortfalls, shortfalls

        report_shortfalls(shortfalls(d), warn, strict)
    ekf = design_ekf(spec)
    plan = quantize(d, ekf, controller)
    if prefix is not None:
        plan.prefix = prefix
    ctx = build_context(plan, d, ekf, numeric)
    files = {job.output: render(job, ctx) for job in core_jobs(plan.prefix, numeric)}
    files["plan.json"] = json.dumps({"context": ctx, "plan": plan.as_dict()}, indent=1, sort_keys=True) + "\n"
    return files, plan


def generate(config, out_dir, *, numeric="fixed", prefix=None, controller="game", warn=None, strict=False):
    """Generate the core of the rig spec at ``config`` into ``out_dir``; returns the paths."""
    files, _ = generate_files(load_spec(config), numeric, prefix, controller, warn=warn, strict=strict)
    return write(out_dir, files)
