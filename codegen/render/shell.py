"""The firmware shell's render jobs and context: the MAVLink flight controller around the core,
the board layer of one target, its start-up code and linker script, or the profile image.

What a board is (its layer's template, clock, links, memory map, interrupt table) is described
by :class:`Board`; the builds that compile these files live in ``hil.build``.
"""

from dataclasses import dataclass, field
from importlib import metadata
from pathlib import PurePosixPath

from .. import tune
from ..modes import MODES
from ..params import parameters
from .jobs import RenderJob

__all__ = ["CAL_SECONDS", "IMAGES", "TAKEN_MESSAGES", "Board", "shell_context", "shell_jobs"]

IMAGES = ("flight", "profile")  #: the flight controller, or the image that times the core's parts
STACK_BYTES = 8192

#: The MAVLink messages the flight controller takes, each with its handler in the shell
#: (``shell/fc/simulator.c.j2``, ``shell/fc/commands.c.j2``); the per-step HIL_SENSOR first, as
#: the parser looks them up in this order. The parser's table holds these alone
#: (``shell/mavlink.h.j2``), so a frame of any other message fails its checksum and is dropped.
TAKEN_MESSAGES = (
    "HIL_SENSOR",
    "HEARTBEAT",
    "SET_ATTITUDE_TARGET",
    "SET_MODE",
    "COMMAND_LONG",
    "COMMAND_INT",
    "PING",
    "TIMESYNC",
    "FILE_TRANSFER_PROTOCOL",
    "TUNNEL",
    "PARAM_REQUEST_LIST",
    "PARAM_REQUEST_READ",
    "PARAM_SET",
)


@dataclass(frozen=True)
class Board:
    """What the shell's templates need to know of one board."""

    name: str
    template: str  #: board-layer template under firmware_templates/
    links: int  #: 2: simulator and ground station on their own links; 1: one link carries both
    bare_metal: bool = False  #: linked with the start-up code and a linker script
    tick_hz: int = 1_000_000_000
    tick_source: str = "CLOCK_MONOTONIC nanoseconds"
    clock_real: bool = True  #: False: the board clock is virtual (QEMU -icount) and jumps while idle
    fpu: bool = False
    baud: int = 921600
    memory: dict = field(default_factory=dict)  #: flash/ram origin and KiB, for the linker script
    irq_table: tuple = ()  #: external interrupt handlers in vector order
    datagram_gcs: bool = False  #: the ground-station link reads datagrams (UDP), not a byte stream
    chip: dict = field(default_factory=dict)  #: what a board layer shared by several parts needs of this one


def _version():
    """``(major, minor, patch)`` of the installed lqigdg, as AUTOPILOT_VERSION carries it."""
    try:
        text = metadata.version("lqigdg")
    except metadata.PackageNotFoundError:
        return (0, 0, 0)
    parts = [int(p) if p.isdigit() else 0 for p in text.split(".")[:3]]
    return tuple(parts + [0] * (3 - len(parts)))


def shell_jobs(prefix, board, image="flight"):
    """The shell's files for ``board``: main (flight or profile image), board header and layer,
    the MAVLink header with the parser's table, and on bare metal the start-up code and linker script."""
    if image not in IMAGES:
        raise ValueError(f"unknown image {image!r}: {' or '.join(IMAGES)}")
    if image == "profile" and not board.bare_metal:
        raise ValueError("the profile image is for bare-metal targets")
    layer = PurePosixPath(board.template).name.removeprefix("board_").removesuffix(".c.j2")
    main = ("fc_main.c", "shell/fc_main.c.j2") if image == "flight" else ("profile_main.c", "boards/profile_main.c.j2")
    jobs = [
        RenderJob("shell/board.h.j2", f"shell/{prefix}_board.h"),
        RenderJob("shell/mavlink.h.j2", f"shell/{prefix}_mavlink.h"),
        RenderJob(main[1], f"shell/{prefix}_{main[0]}"),
        RenderJob(board.template, f"shell/{prefix}_board_{layer}.c"),
    ]
    if board.bare_metal:
        jobs += [
            RenderJob("boards/startup_cortexm.c.j2", f"shell/{prefix}_startup.c"),
            RenderJob("boards/cortexm.ld.j2", "shell/link.ld"),
        ]
    return jobs


CAL_SECONDS = 2.0  #: how long a preflight calibration averages the resting rig's samples


def shell_context(spec, plan, board, *, numeric, links, signing_key=None, steps=2000):
    """Everything the shell's templates print, as plain data."""
    s = spec.sensors
    p = plan.prefix
    return {
        "p": p,
        "P": p.upper(),
        "rig": spec.name,
        "spec_hash": spec.hash,
        "spec_hash8": [spec.hash[2 * i : 2 * i + 2] for i in range(8)],
        **dict(zip(("version_major", "version_minor", "version_patch"), _version(), strict=True)),
        "heading": spec.estimator.heading,
        "numeric": numeric,
        "controller": plan.controller,
        "tune": tune.LAYOUT,
        "tune_answers": "; ".join(f"{k} {v.split(' (')[0]}" for k, v in tune.ANSWERS.items()),
        "gains_id": tune.set_id(spec),
        "params": [vars(q) for q in parameters(spec)],
        "taken_messages": TAKEN_MESSAGES,
        "modes": [vars(m) | {"custom_mode": m.custom_mode} for m in MODES],
        "gravity": repr(spec.sensors.gravity),
        "cal_seconds": CAL_SECONDS,
        "cal_samples": round(CAL_SECONDS / spec.control.Ts),
        "x_scale": repr(1.0 if numeric == "float" else 2.0 ** -plan.f["X"]),
        "i_scale": repr(1.0 if numeric == "float" else 2.0 ** -plan.f["I"]),
        "gyro_lsb": repr(s.gyro.resolution),
        "acc_lsb": repr(s.accel.resolution),
        "mag_lsb": repr(s.mag.resolution),
        "links": links,
        "signing_key": None if signing_key is None else list(bytes(signing_key)),
        "Ts": repr(spec.control.Ts),
        "datagram_gcs": board.datagram_gcs,
        "tick_hz": board.tick_hz,
        "clock_real": board.clock_real,
        "tick_source": board.tick_source,
        "board": board.name,
        "baud": board.baud,
        "fpu": board.fpu,
        "irq_table": list(board.irq_table),
        "irq_names": [n for n in board.irq_table if n != "Default_Handler"],
        "stack_bytes": STACK_BYTES,
        "steps": int(steps),
        "chip": dict(board.chip),
        **board.memory,
    }
