"""Targets: the boards the firmware is built for (:mod:`.boards`), QEMU (:mod:`.qemu`), the serial
budget (:mod:`.budget`) and the instruction profile on the emulated Cortex-M (:mod:`.profile`)."""

from .boards import TARGETS, Target

__all__ = ["TARGETS", "Target"]
