"""Set-point profiles: functions of time (s) to [roll, pitch, yaw] in rad.

``square`` defaults to the paper's Fig 14: 0.02 Hz, ±20° on roll and pitch.
"""

import csv
import math

__all__ = ["AXES", "PROFILES", "from_csv", "make_profile"]

AXES = {"roll": (0,), "pitch": (1,), "yaw": (2,), "roll+pitch": (0, 1), "all": (0, 1, 2)}
PROFILES = ("step", "square", "sine", "chirp", "prbs", "multisine")
#: multisine: each axis at ``freq`` times its ratio, ``amplitude`` times its gain (the rig's yaw
#: input gain is the smallest, so yaw swings twice as far); distinct frequencies keep the axes'
#: inertial and gyroscopic couplings apart
MULTISINE_RATIO = (1.0, 1.5, 2.0 / 3.0)
MULTISINE_GAIN = (1.0, 1.0, 2.0)


def _shape(name, amplitude, freq, duration, f1=None):
    if name == "step":
        return lambda t: amplitude if t >= 1.0 else 0.0
    if name == "square":
        return lambda t: amplitude if math.floor(2 * freq * t) % 2 == 0 else -amplitude
    if name == "sine":
        return lambda t: amplitude * math.sin(2 * math.pi * freq * t)
    if name == "prbs":  # pseudo-random binary sequence, one bit per 1/freq s (15-bit LFSR, fixed seed)
        bits, state = [], 0x5A5A
        for _ in range(max(1, int(duration * freq) + 1)):
            state = ((state << 1) | (((state >> 14) ^ (state >> 13)) & 1)) & 0x7FFF
            bits.append(1.0 if state & 1 else -1.0)
        return lambda t: amplitude * bits[min(int(t * freq), len(bits) - 1)] if t >= 0 else 0.0
    if name == "chirp":  # linear frequency sweep freq -> f1 over the duration
        f1 = f1 or 10 * freq
        k = (f1 - freq) / max(duration, 1e-9)
        return lambda t: amplitude * math.sin(2 * math.pi * (freq * t + 0.5 * k * t * t))
    raise ValueError(f"unknown profile {name!r}: {', '.join(PROFILES)} or csv:FILE")


def make_profile(name, *, axes="roll+pitch", amplitude_deg=20.0, freq=0.02, duration=60.0):
    """A profile by name; ``csv:FILE`` reads columns ``t, roll, pitch, yaw`` (s, degrees)."""
    import numpy as np

    if name.startswith("csv:"):
        return from_csv(name[4:])
    if axes not in AXES:
        raise ValueError(f"unknown axes {axes!r}: {', '.join(AXES)}")
    idx = AXES[axes]
    if name == "multisine":
        amp = math.radians(amplitude_deg)

        def multisine(t):
            v = np.zeros(3)
            for i in idx:
                v[i] = amp * MULTISINE_GAIN[i] * math.sin(2 * math.pi * freq * MULTISINE_RATIO[i] * t)
            return v

        return multisine
    f = _shape(name, math.radians(amplitude_deg), freq, duration)

    def profile(t):
        v = np.zeros(3)
        v[list(idx)] = f(t)
        return v

    return profile


def from_csv(path):
    """Piecewise-constant profile from a CSV with a header ``t,roll,pitch,yaw`` (s, degrees)."""
    import numpy as np

    rows = []
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        missing = {"t", "roll", "pitch", "yaw"} - set(reader.fieldnames or ())
        if missing:
            raise ValueError(f"{path}: missing columns {sorted(missing)} (need t, roll, pitch, yaw)")
        for i, r in enumerate(reader, start=2):
            try:
                rows.append([float(r[k]) for k in ("t", "roll", "pitch", "yaw")])
            except ValueError:
                raise ValueError(f"{path}: line {i}: not a number") from None
    if not rows:
        raise ValueError(f"{path}: no rows")
    a = np.array(rows)
    if np.any(np.diff(a[:, 0]) < 0):
        raise ValueError(f"{path}: times must not decrease")

    def profile(t):
        i = np.searchsorted(a[:, 0], t, side="right") - 1
        return np.radians(a[max(i, 0), 1:]) if i >= 0 else np.zeros(3)

    return profile
