"""Tuning the game from the ground station: redesign with new weights, check, upload, verify.

:class:`Tuner` holds the rig spec the firmware was built from and the build's fixed-point plan;
:meth:`Tuner.propose` designs the rig again with new weights (:func:`codegen.tune.propose`) and
refuses, in one line, a design that is infeasible or whose gains the build cannot take.
:func:`send_gains` uploads a checked set in one TUNNEL message and waits for the vehicle's
answer, whose echo of the set in force must be the set sent.
"""

from pymavlink import mavutil

from codegen import tune

from .commands import CommandRefusedError
from .link import LinkLostError

__all__ = ["Tuner", "apply_tunes", "query_gains", "send_gains"]

M = mavutil.mavlink


class Tuner:
    """The redesign loop of one rig: its spec (as built), its plans, and the weights tuned so far.

    Parameters
    ----------
    spec_path : path
        The rig spec the firmware was generated from: its hash names the build.
    """

    def __init__(self, spec_path):
        from codegen.design import design
        from codegen.estimator import design_ekf
        from codegen.spec import parse_spec
        from codegen.tomlfile import read_toml

        self.path = spec_path
        self.data = read_toml(spec_path)
        self.spec = parse_spec(self.data, spec_path)
        if self.spec.codegen is None:
            raise tune.TuneSyntaxError(f"{spec_path}: has no [codegen]: it is not the spec of a build")
        self.design = design(self.spec).require_feasible()
        self._ekf = design_ekf(self.spec)
        self._plans = {}
        #: the :class:`~codegen.tune.Proposal` in force as far as this ground station knows: the
        #: spec's own design until a set it sent is in force
        self.flying = tune.Proposal(self.spec, self.design, None, {})

    @property
    def tunes(self):
        """``{axis: changes}`` of the set in force (empty: the spec's own weights)."""
        return self.flying.tunes

    def adopt(self, proposal):
        """``proposal`` is in force now (its set was accepted)."""
        self.flying = proposal

    def plan(self, controller):
        """The build's fixed-point plan for ``controller`` (``game`` or ``lqr``)."""
        if controller not in self._plans:
            from codegen.fixedpoint.quantize import quantize

            self._plans[controller] = quantize(self.design, self._ekf, controller)
        return self._plans[controller]

    def weights(self, axis, tunes=None):
        """``{"Q": [3], "R", "Rd"}`` of ``axis`` with ``tunes`` (default: those in force) applied."""
        w = self.spec.weights(axis)
        out = {"Q": [float(v) for v in w.Q.diagonal()], "R": float(w.R), "Rd": float(w.Rd)}
        out.update((tunes if tunes is not None else self.tunes).get(axis, {}))
        return out

    def propose(self, tunes, controller="game", numeric="fixed"):
        """The :class:`~codegen.tune.Proposal` of the weights in force updated by ``tunes``.

        Raises
        ------
        LqigdgError
            Infeasible (the nearest feasible choice named), invalid weights, or a gain the build's
            formats cannot hold ("regenerate with margin M").
        """
        merged = {a: dict(c) for a, c in self.tunes.items()}
        for axis, changes in tunes.items():
            merged.setdefault(axis, {}).update(changes)
        return tune.propose(self.data, self.path, merged, self.plan(controller), controller, numeric)


def _answer(link, timeout):
    def is_answer(m):
        return (
            m.get_type() == "TUNNEL"
            and m.payload_type == tune.LAYOUT["payload_type"]
            and tune.unpack_answer(bytes(m.payload[: m.payload_length])) is not None
        )

    m = link.wait_for(is_answer, timeout)
    return tune.unpack_answer(bytes(m.payload[: m.payload_length]))


def _tunnel(link, payload):
    data = bytes(payload) + bytes(128 - len(payload))
    link.mav.tunnel_send(*link.target, tune.LAYOUT["payload_type"], len(payload), data)


def query_gains(link, timeout=3.0):
    """The vehicle's :class:`~codegen.tune.Answer` to "which set is in force" (its kind of build too)."""
    _tunnel(link, tune.pack_query())
    return _answer(link, timeout)


def send_gains(link, build_hash, gains, *, even_armed=False, timeout=3.0):
    """Upload ``gains`` to the build of spec hash ``build_hash``; returns the answer once in force.

    Raises
    ------
    CommandRefusedError
        The vehicle refused the set (the reason is in the message; the set in force is unchanged),
        or answered with a set in force that is not the one sent.
    LinkLostError
        No answer within ``timeout``.
    """
    _tunnel(link, tune.pack_set(build_hash, gains, even_armed=even_armed))
    try:
        answer = _answer(link, timeout)
    except LinkLostError:
        raise LinkLostError(f"no answer to the gain set {gains.set_id:08x} within {timeout:g} s") from None
    if not answer.accepted:
        raise CommandRefusedError(
            f"gain set {gains.set_id:08x} refused: {answer.reason}; {answer.gains.set_id:08x} stays in force"
        )
    if answer.gains != gains:
        raise CommandRefusedError(
            f"gain set {gains.set_id:08x}: the vehicle echoed {answer.gains.set_id:08x} with other words"
        )
    return answer


def apply_tunes(link, tuner, tunes, *, even_armed=False, timeout=3.0):
    """Design ``tunes`` for the vehicle's build (it is asked which), upload and verify them.

    Returns ``(before, proposal)``: the vehicle's answer before, and the proposal now in force.

    Raises
    ------
    LqigdgError
        The design is infeasible or the build cannot take its gains (nothing was sent).
    CommandRefusedError, LinkLostError
        As :func:`send_gains`.
    """
    before = query_gains(link, timeout)
    proposal = tuner.propose(tunes, before.controller, before.numeric)
    send_gains(link, tuner.spec.hash, proposal.gains, even_armed=even_armed, timeout=timeout)
    tuner.adopt(proposal)
    return before, proposal
