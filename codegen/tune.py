"""Tuning the game on the rig: new weights, the design again, and the gain set the firmware takes.

A *gain set* is what the firmware keeps in RAM and a ground station may replace without
reflashing (``<p>_gains_t``): the nine gains ``K`` (rows roll, pitch, yaw over [rate, angle - ref,
integral]) and the three integrator limits, in the compiled build's own words (each gain in its
Q format for a fixed build, float for a float build). It travels in one TUNNEL message
(:data:`LAYOUT`), so it arrives whole or not at all, and on a signed build it is signed.

The set id is the first 32 bits of the rig spec's hash with the new weights: a hash of the
design inputs. The compiled set's id is that of the spec itself, so a set sent with the spec's own
weights has the compiled id and the compiled words, bit for bit.

The gains the firmware boots with and the gains computed here come from the same code: the
design of :mod:`codegen.design`, quantized into the formats the build's plan chose
(:func:`codegen.fixedpoint.quantize.quantize`), checked against the limits its proofs hold for
(``K_LIM``; an integrator limit within its format).
"""

import copy
import math
import re
import struct
from dataclasses import dataclass

import numpy as np

from .errors import LqigdgError

__all__ = [
    "ANSWERS",
    "AXES",
    "ENTRIES",
    "LAYOUT",
    "Answer",
    "GainSet",
    "GainSetError",
    "Proposal",
    "TuneSyntaxError",
    "compiled_set",
    "gain_set",
    "pack_query",
    "pack_set",
    "parse_tune",
    "propose",
    "retuned_data",
    "set_id",
    "unpack_answer",
]

AXES = ("roll", "pitch", "yaw")
TERMS = ("rate", "angle", "integral")
#: the twelve words of a set, in order, as a refusal names them
ENTRIES = tuple(f"{a} {t} gain" for a in AXES for t in TERMS) + tuple(f"{a} integrator limit" for a in AXES)

#: The TUNNEL payload of a gain set, declared once: the firmware's parser is rendered from it.
#: ``payload_type`` is in the range MAVLink's TUNNEL leaves to local use (above 32767).
LAYOUT = {
    "payload_type": 0x8A11,
    "op_set": 1,  #: ground station -> vehicle: a set to put in force
    "op_query": 2,  #: ground station -> vehicle: which set is in force
    "op_answer": 3,  #: vehicle -> ground station: the answer to either
    "flag_even_armed": 1,  #: a set's flags bit: put it in force even while armed in ATTITUDE
    # a set: op u8, flags u8, the build's spec hash (8 bytes), set id u32, 12 words; little-endian
    "set_build": 2,
    "set_id": 10,
    "set_words": 14,
    "set_length": 62,
    # an answer: op u8, status u8, entry u8 (1 + the word refused, 0: none), kind u8 (bit 0: float
    # build, bit 1: LQR build), the id in force u32, the 12 words in force
    "answer_id": 4,
    "answer_words": 8,
    "answer_length": 56,
}
#: an answer's status: 0, the set is in force; else why it was refused (the set in force is unchanged)
ANSWERS = {
    0: "in force",
    1: "designed for another build",
    2: "armed in ATTITUDE (select LEVEL_HOLD, disarm, or ask for it explicitly)",
    3: "a calibration is running",
    4: "beyond the compiled limits",
    5: "malformed",
}

_SPEC_KEYS = {"Q": "Q", "R": "R", "RD": "Rd"}


class GainSetError(LqigdgError):
    """A design whose gains the compiled build cannot take (its formats are the obstacle)."""


class TuneSyntaxError(LqigdgError):
    """A ``--tune`` text that does not say ``axis:Q=a,b,c;R=r;Rd=d``."""


def parse_tune(text):
    """``"roll:Q=0.2,5,20;R=1;Rd=10"`` as ``("roll", {"Q": [0.2, 5.0, 20.0], "R": 1.0, "Rd": 10.0})``.

    Any of Q, R and Rd may be left out (it keeps its value); Q is the diagonal over [rate, angle - ref,
    integral].
    """
    m = re.fullmatch(r"\s*([a-z]+)\s*:(.*)", text)
    if m is None or m.group(1) not in AXES:
        raise TuneSyntaxError(f"--tune {text!r}: must start with roll:, pitch: or yaw:")
    axis, changes = m.group(1), {}
    for part in filter(None, (p.strip() for p in m.group(2).split(";"))):
        key, eq, value = part.partition("=")
        name = _SPEC_KEYS.get(key.strip().upper())
        if not eq or name is None:
            raise TuneSyntaxError(f"--tune {text!r}: {part!r} is not Q=a,b,c, R=r or Rd=d")
        try:
            numbers = [float(v) for v in value.split(",")]
        except ValueError:
            raise TuneSyntaxError(f"--tune {text!r}: {name} must be numbers, got {value.strip()!r}") from None
        if not all(math.isfinite(v) and v >= 0 for v in numbers) or (name != "Q" and numbers[0] <= 0):
            raise TuneSyntaxError(f"--tune {text!r}: {name} must be finite, Q's entries >= 0, R and Rd > 0")
        if len(numbers) != (3 if name == "Q" else 1):
            raise TuneSyntaxError(
                f"--tune {text!r}: {name} takes {3 if name == 'Q' else 1} number(s), got {len(numbers)}"
            )
        changes[name] = numbers if name == "Q" else numbers[0]
    if not changes:
        raise TuneSyntaxError(f"--tune {text!r}: names no weight (Q=..., R=..., Rd=...)")
    return axis, changes


def retuned_data(data, tunes):
    """A copy of a rig spec's TOML data with ``tunes`` (``{axis: changes}``) in ``[control.<axis>]``.

    A weight equal to the file's keeps the file's own value, so the spec's own weights give the
    spec's own hash.
    """
    out = copy.deepcopy(data)
    for axis, changes in tunes.items():
        table = out.setdefault("control", {}).setdefault(axis, {})
        for key, value in changes.items():
            old = table.get(key)
            same = old is not None and np.shape(old) == np.shape(value) and np.allclose(old, value, rtol=0, atol=0)
            if not same:
                table[key] = value
    return out


def set_id(spec):
    """The set id of ``spec``'s design: the first 32 bits of its hash."""
    return int(spec.hash[:8], 16)


@dataclass(frozen=True)
class GainSet:
    """A gain set in a build's words: ``words`` are 12 ints (fixed) or floats (float build)."""

    set_id: int
    words: tuple
    numeric: str

    def values(self, plan):
        """The 12 words as real numbers (gains, then integrator limits)."""
        if self.numeric == "float":
            return [float(w) for w in self.words]
        fracs = [c.frac for c in plan.arrays["K"]] + [plan.f["I"]] * 3
        return [w / 2.0**f for w, f in zip(self.words, fracs, strict=True)]


def gain_set(plan, design, controller, numeric):
    """The gain set of ``design`` in the words of the build ``plan`` was made for.

    Raises
    ------
    GainSetError
        A gain beyond its limit ``K_LIM``, an integral gain of the other sign, or an integrator
        limit its format cannot hold. The message names the first and the margin that would fit
        them all (``[codegen] margin``).
    """
    from .fixedpoint.kernels import q

    K = design.gain_matrix(controller)
    u_lim = design.model.moment_limits
    words, over, sign = [], [], None
    for j, (k, c, lim) in enumerate(zip(K.ravel(), plan.arrays["K"], plan.arrays["K_LIM"], strict=True)):
        w = float(np.float32(k)) if numeric == "float" else q(float(k), c.frac)
        words.append(w)
        if abs(w) > (lim.real if numeric == "float" else lim.value):
            over.append((j, abs(k), lim.real, _least_margin(abs(k), abs(c.real))))
        if j % 3 == 2 and np.sign(k) != plan.arrays["KI_SIGN"][j // 3].value:
            sign = sign if sign is not None else j
    fi, i_range = plan.f["I"], plan.rng("I")
    i_max0 = max(plan.c[a.i_max].real for a in _axis_keys())
    for i in range(3):
        i_max = u_lim[i] / abs(K[i, 2]) if K[i, 2] != 0 else math.inf
        w = float(np.float32(i_max)) if numeric == "float" else (q(i_max, fi) if math.isfinite(i_max) else 2**31)
        words.append(w)
        if not (i_max < i_range and (numeric == "float" or w <= 2**31 - 1)):
            over.append((9 + i, i_max, i_range, _least_margin(i_max, i_max0)))
    if sign is not None:
        raise GainSetError(
            f"{ENTRIES[sign]}: {K.ravel()[sign]:.6g} has the other sign than the compiled one; "
            "the build's anti-windup depends on it: regenerate with these weights"
        )
    if over:
        j, value, lim, _ = over[0]
        need = math.ceil(max(r for *_, r in over) * 100) / 100
        margin = design.spec.codegen.margin
        raise GainSetError(
            f"{ENTRIES[j]} {value:.6g} is beyond its compiled limit {lim:.6g}: regenerate with "
            f"margin {max(need, margin):.2f} ([codegen] margin, now {margin:g})"
        )
    return GainSet(set_id(design.spec), tuple(words), numeric)


def _least_margin(value, compiled):
    """The smallest ``[codegen] margin`` whose formats hold ``value`` where the build's hold ``compiled``.

    A format is chosen for ``compiled × margin`` and holds up to ``2^(1 + floor(log2(compiled ×
    margin)))`` (:func:`~codegen.fixedpoint.plan.const_frac`, :func:`~codegen.fixedpoint.plan.frac_for`),
    strictly more than any ``value`` below it: the least margin lifts ``compiled × margin`` to
    ``2^floor(log2(value))``.
    """
    return 2.0 ** math.floor(math.log2(value)) / compiled if math.isfinite(value) else math.inf


def compiled_set(plan, spec, numeric):
    """The set the build of ``plan`` boots with (``<p>_gains_default``)."""
    if numeric == "float":
        words = [c.real for c in plan.arrays["K"]] + [plan.c[a.i_max].real for a in _axis_keys()]
        words = [float(np.float32(w)) for w in words]
    else:
        words = [c.value for c in plan.arrays["K"]] + [plan.c[a.i_max].value for a in _axis_keys()]
    return GainSet(set_id(spec), tuple(words), numeric)


def _word_bytes(words, numeric):
    return struct.pack("<12f" if numeric == "float" else "<12i", *words)


def pack_set(build_hash, gains, *, even_armed=False):
    """The TUNNEL payload that sends ``gains`` to the build whose spec hash is ``build_hash``."""
    flags = LAYOUT["flag_even_armed"] if even_armed else 0
    head = struct.pack("<BB8sI", LAYOUT["op_set"], flags, bytes.fromhex(build_hash[:16]), gains.set_id)
    body = head + _word_bytes(gains.words, gains.numeric)
    assert len(body) == LAYOUT["set_length"]
    return body


def pack_query():
    """The TUNNEL payload that asks which set is in force."""
    return bytes([LAYOUT["op_query"]])


@dataclass(frozen=True)
class Answer:
    """The vehicle's answer: ``status`` (:data:`ANSWERS`), the word refused, the set in force."""

    status: int
    entry: int  #: 1 + the index in :data:`ENTRIES` of the word refused; 0 if none
    numeric: str
    controller: str
    gains: GainSet  #: the set in force after the answer

    @property
    def accepted(self):
        return self.status == 0

    @property
    def reason(self):
        why = ANSWERS.get(self.status, f"status {self.status}")
        return f"{why}: {ENTRIES[self.entry - 1]}" if self.entry and self.entry <= len(ENTRIES) else why


def unpack_answer(payload):
    """An :class:`Answer` from a TUNNEL payload, or ``None`` if it is not one."""
    if len(payload) < LAYOUT["answer_length"] or payload[0] != LAYOUT["op_answer"]:
        return None
    kind = payload[3]
    numeric = "float" if kind & 1 else "fixed"
    (sid,) = struct.unpack_from("<I", payload, LAYOUT["answer_id"])
    words = struct.unpack_from("<12f" if numeric == "float" else "<12i", payload, LAYOUT["answer_words"])
    return Answer(payload[1], payload[2], numeric, "lqr" if kind & 2 else "game", GainSet(sid, tuple(words), numeric))


@dataclass
class Proposal:
    """A tuned design, checked: its spec, design, gain set and predicted flown step per axis."""

    spec: object
    design: object
    gains: GainSet | None  #: None for the spec's own design before a build is known
    tunes: dict

    def step_response(self, controller="game", t_end=6.0):
        """``(t, y)`` of :func:`codegen.design.flown.step_responses` for this design."""
        from .design.flown import step_responses

        return step_responses(self.design, controller, t_end)

    def predicted(self, controller="game"):
        """Per axis, the step metrics and margins of the loop that flies (estimator and rotor lag)."""
        key = "step" if controller == "game" else "step_lqr"
        return {
            a: {"step": self.design.flown[a]["lqg"][key], "margins": self.design.flown[a]["lqg"]["margins"]}
            for a in AXES
        }


def propose(data, path, tunes, plan, controller="game", numeric="fixed"):
    """Design the rig of the spec ``data`` (read from ``path``) with ``tunes`` and check its gain set.

    ``plan`` is the compiled build's (of the spec without the tunes).

    Raises
    ------
    SpecError
        The weights are not valid weights.
    InfeasibleDesignError
        The game has no saddle point with them; the message names the nearest feasible choice.
    GainSetError
        The build's formats cannot hold the gains (:func:`gain_set`).
    """
    from .design import design
    from .spec import parse_spec

    spec = parse_spec(retuned_data(data, tunes), path)
    d = design(spec).require_feasible()
    return Proposal(spec, d, gain_set(plan, d, controller, numeric), dict(tunes))


def _axis_keys():
    """:data:`codegen.fixedpoint.keys.AXIS_KEYS`, imported when used (the package loads scipy)."""
    from .fixedpoint.keys import AXIS_KEYS

    return AXIS_KEYS
