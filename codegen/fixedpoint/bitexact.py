"""Bit-exact Python model of the generated fixed-point core (EKF, controller, mixer).

Each method performs what one C function of ``firmware_templates/core`` performs, with the
kernels of :mod:`codegen.fixedpoint.kernels` and the formats of a
:class:`~codegen.fixedpoint.quantize.FixedPlan`. Its arithmetic (the process model and the
covariance predict, the measurement model and its Jacobian, the scalar rows and updates, the
conditioning, the alignment, the control law, the mixer, the integrators) it runs from the
statement lists the C is printed from (:mod:`codegen.fixedpoint.expressions`). What lies between
the lists is written here as in the C: the order, the gates, the angle wraps and the trigonometry's
kernel calls. The golden files, the QEMU replays and the bit-exact tests hold the two to
identical outputs.

Interface (integer units at the core's boundary):

* inputs: gyro, accelerometer and magnetometer in raw sensor counts (int16; LSBs from the
  spec), yaw encoder in counts (int32), references in Q3.28 rad, ``armed`` 0/1;
* outputs: rotor commands uint16, 0 = Ω_min (idle) .. 65535 = Ω_max; moments in the ``U``
  format (N·m); estimated state in the ``X`` format.
"""

import functools
from collections import Counter
from contextlib import contextmanager

from . import (
    alignment,
    conditioning,
    control_law,
    covariance,
    expressions,
    integrator,
    kernels,
    keys,
    measurement,
    mixer,
    process,
    scalar_gain,
    scalar_row,
)
from .expressions import Kernels
from .jacobian import group_rows
from .kernels import rshift, sat32
from .plan import KeyTable

__all__ = ["FixedCore", "count_operations", "operations_per_call"]

_COUNT = None  # a Counter while count_operations() is active


@contextmanager
def count_operations():
    """Count, while active, the operations the model performs as the C core names them:
    ``mul`` (a 32×32→64 product: ``<p>_prod``, ``<p>_mul``), ``div``
    (``<p>_div``), ``sincos``, ``atan2`` and ``sqrt`` (``<p>_isqrt64``, ``<p>_hypot``,
    ``<p>_sqrt_prod``): each kernel call once, not the products inside it."""
    global _COUNT
    outer, _COUNT = _COUNT, Counter()
    try:
        yield _COUNT
    finally:
        _COUNT = outer


def _counted(name, fn):
    def call(*args):
        if _COUNT is not None:
            _COUNT[name] += 1
        return fn(*args)

    return call


sincos_q30 = _counted("sincos", kernels.sincos_q30)
div_round = _counted("div", kernels.div_round)


def _prod(a, b):
    """``<p>_prod``: the 64-bit product of two int32."""
    if _COUNT is not None:
        _COUNT["mul"] += 1
    return a * b


_sh = kernels.sh


def _mul(a, b, n):
    """``<p>_mul``: ``sat32(sh(a*b, n))``."""
    return sat32(_sh(_prod(a, b), n))


rmul = _mul
_Z, _X, _NU, _DELTA, _S_TAB = (tuple(f"{a}[{i}]" for i in range(9)) for a in ("z", "x", "nu", "delta", "s_tab"))
_CE = tuple(f"ce[{k}]" for k in range(36))  #: the C's names of the table's elements
#: the expressions' kernels, counted
_KERNELS = Kernels(mul=_mul, prod=_prod, clip=_counted("sqrt", kernels.clip), div=_counted("div", kernels.div))
_V = tuple(f"v[{m}]" for m in range(9))
_Q_DIAG = tuple(f"q_diag[{k}]" for k in range(9))
#: the C's names of P~(j, m), j <= m, in its symmetric storage, with j and m: the conditioning's
#: (``P``, its argument) and the scalar updates' (``ekf->P``)
_P_CONDITION, _P_UPPER = (
    tuple((f"{array}[{b['e']}]", b["j"], b["m"]) for b in scalar_gain.UPPER) for array in ("P", "ekf->P")
)


_clamp = kernels.clamp


@functools.cache
def _row_list(i, cols, keys):
    """Scalar ``i``'s row (:func:`scalar_row.statements`) as one list, built once for its states
    and names, so that every core of the plan runs the same compiled function."""
    return sum(scalar_row.statements(i, cols, keys), ())


@functools.cache
def _update_lists(keys):
    """The update of the group whose names are ``keys`` (:mod:`scalar_gain`), built once: the
    gate, 1/s, then k and delta (one list, for each state), and P~."""
    gain = scalar_gain.gain(keys) + scalar_gain.correction(keys)
    return ((("q_t fails", scalar_gain.gate(keys)),), scalar_gain.inverse(keys), gain, scalar_gain.rank_one(keys))


class FixedCore:
    """The fixed-point core: ``reset``, ``step``; state held in plain attributes.

    Parameters
    ----------
    plan : FixedPlan
    """

    def __init__(self, plan):
        self.p = plan
        c = plan.c
        self.C = KeyTable("constant", {k: v.value for k, v in c.items()})
        self.A = KeyTable("table", {k: [x.value for x in v] for k, v in plan.arrays.items()})
        #: the gains in force (raw words), as ``<p>_gains_t``: the compiled ones until replaced
        self.k = list(self.A["K"])
        self.i_max = [self.C[a.i_max] for a in keys.AXIS_KEYS]
        starts, n_nu = plan.innovations()
        self._hb = starts[2][1]  # the heading's first ν
        self._nu = _NU[:n_nu]  # the ν the update fuses or gates
        self._e_nz = tuple(plan.e_nz())  # the structural zeros of E are never formed nor summed
        #: the covariance predict's steps (:mod:`covariance`) and its shifts, E's format's among them
        self._predict = covariance.program(tuple(map(tuple, plan.jacobian_nz))) if plan.ekf_kind == "ekf" else ()
        self._predict_shifts = {**plan.sh, "F.E": plan.f["E"]} if plan.ekf_kind == "ekf" else plan.sh
        self._law = tuple(control_law.channel(plan, i) for i in range(3))
        self._yaw_sign = {f"yaw_sign[{i}]": sg for i, sg in enumerate(self.A["YAW_SIGN"])}
        self._room = tuple(mixer.room(i, sg) for i, sg in enumerate(self.A["YAW_SIGN"]))
        #: each fused scalar's row (:mod:`scalar_row`), all its statements, by the scalar's index
        self._rows = {
            i: _row_list(i, tuple(plan.h_nz[i]), g.keys)
            for g, first in (plan.scalar_starts() if plan.ekf_kind == "ekf" else ())
            for i in range(first, first + g.scalars)
        }
        #: each group's update (:mod:`scalar_gain`), by its plan names
        self._gains = {g.keys: _update_lists(g.keys) for g in plan.groups}
        self._tables = dict(zip(_CE, self.A["CE"], strict=True)) if "CE" in plan.arrays else {}
        self._tables |= dict(zip(_S_TAB, self.A["S"], strict=True))
        if "MAG_N" in plan.arrays:
            self._tables |= {f"mag_n[{i}]": m for i, m in enumerate(self.A["MAG_N"])}
        self.reset()

    # ---- life cycle -------------------------------------------------------------------
    def reset(self):
        self.x = [0] * 9
        one = self.C["P_ONE"]
        self.P = [[one if i == j else 0 for j in range(9)] for i in range(9)]
        self.aligned = False
        self.rejected = 0
        self.integ = [0, 0, 0]
        self.u_ach = [0, 0, 0]
        self.omega_r = 0

    # ---- helpers ------------------------------------------------------------------------
    def _wrap(self, a):
        pi, two = self.C["PI"], self.C["TWO_PI"]
        if a >= pi:
            a -= two
        elif a < -pi:
            a += two
        return a

    def _to_angle(self, x):
        return _sh(x, self.p.sh["X_TO_A"])

    # ---- EKF: process model ------------------------------------------------------------
    def _trig(self, kinematics=False):
        """sin and cos of roll and the clamped pitch; with ``kinematics``, 1/cos and tan too
        (else 0: the measurement model does not need them, and the C leaves them out)."""
        x, C, sh = self.x, self.C, self.p.sh
        sphi, cphi = sincos_q30(self._to_angle(x[3]))
        th = _clamp(x[4], -C["TILT"], C["TILT"])
        sth, cth = sincos_q30(self._to_angle(th))
        sec = div_round(1 << 30, cth, sh["SEC_DIV"]) if kinematics else 0
        tan = rmul(sth, sec, 30) if kinematics else 0
        return sphi, cphi, sth, cth, sec, tan

    def _process_values(self, trig):
        """The names :mod:`codegen.fixedpoint.process` reads, at the state now."""
        x, u = self.x, self.u_ach
        sphi, cphi, sth, _cth, sec, tan = trig
        return {
            "p": x[0],
            "q": x[1],
            "r": x[2],
            "omega_r": self.omega_r,
            "u[0]": u[0],
            "u[1]": u[1],
            "u[2]": u[2],
            "t.sphi": sphi,
            "t.cphi": cphi,
            "t.sth": sth,
            "t.sec": sec,
            "t.tan": tan,
        }

    def _derivatives(self, values):
        """ẋ (XD format) of eqs (15)-(20) into ``values`` (``xd[i]``, and the intermediates w, dw)."""
        expressions.run(process.DERIVATIVES, values, self.C, self.p.sh, _KERNELS)

    def _jacobian(self, values):
        """∂ẋ/∂x's non-zeros (J format, ``J[6 i + j]``) into ``values``, from :meth:`_derivatives`'."""
        expressions.run(process.JACOBIAN, values, self.C, self.p.sh, _KERNELS)

    def predict(self):
        """Propagate state (Euler step) and scaled covariance ``P ← F P Fᵀ + Q``; the update conditions it."""
        sh, C, A = self.p.sh, self.C, self.A
        values = self._process_values(self._trig(kinematics=True))
        self._derivatives(values)
        if self.p.ekf_kind == "ekf":
            self._jacobian(values)
        values |= dict(zip(_X, self.x, strict=True))
        expressions.run_each(process.EULER, values, C, sh, _KERNELS, "i", range(6))
        self.x[:6] = [values[key] for key in _X[:6]]
        for i in (3, 4, 5):
            self.x[i] = self._wrap(self.x[i])
        if self.p.ekf_kind != "ekf":
            return
        values |= self._tables
        expressions.run_each(process.E_ENTRY, values, C, sh, _KERNELS, "k", self._e_nz)
        P = self.P
        values |= {name: P[j][m] for name, j, m in _P_CONDITION}
        values |= dict(zip(_Q_DIAG, A["Q_DIAG"], strict=True))
        expressions.run_sequence(self._predict, values, C, self._predict_shifts, _KERNELS)
        for name, j, m in _P_CONDITION:
            P[j][m] = P[m][j] = values[name]

    def _condition(self):
        """Diagonal into [P_FLOOR, P_MAX]; off-diagonals within Cauchy-Schwarz (:mod:`conditioning`)."""
        values = self._covariance(_P_CONDITION)
        expressions.run(conditioning.STATEMENTS, values, self.C, self.p.sh, _KERNELS)
        self._take_covariance(values, _P_CONDITION)

    # ---- EKF: measurements -------------------------------------------------------------
    def _h_and_H(self, trig, z):
        """Innovations ν and scaled Jacobian rows h̃ for every scalar, in group formats, and the
        vector sensors' components along their predicted vectors (group, ν), gated and not fused.

        The arithmetic is :mod:`codegen.fixedpoint.measurement`'s and
        :mod:`codegen.fixedpoint.jacobian`'s, run in the order the update runs it. The
        steady-state filter's gains are constant: it forms no rows (``rows`` is then empty) and
        gates the raw axes.
        """
        x, C, sh = self.x, self.C, self.p.sh
        full = self.p.ekf_kind == "ekf"
        sphi, cphi, sth, cth, _sec, _tan = trig
        gyro, accel, heading = self.p.groups  # in update order; the heading is MAG or ENC
        hb = self._hb
        v = dict(zip(_Z, z, strict=False)) | dict(zip(_X, x, strict=True)) | self._tables  # z: the plan's N_MEAS
        v |= {"t.sphi": sphi, "t.cphi": cphi, "t.sth": sth, "t.cth": cth}

        def run(statements, per_axis=False):
            expressions.run_each(statements, v, C, sh, _KERNELS, "i", range(3) if per_axis else (0,), {"hb": hb})

        rows, unexplained = [], []
        rows += group_rows(gyro.name, gyro.scalars, v, C, _KERNELS) if full else []
        run(measurement.GYRO_AXIS, per_axis=True)
        run(measurement.ACCEL)
        run(measurement.ACCEL_AXIS, per_axis=True)
        if full:
            run(measurement.ACCEL_TURNED)
            rows += group_rows(accel.name, accel.scalars, v, C, _KERNELS)
            unexplained.append((accel, v["nu_f"]))
        if self.p.heading == "magnetometer" and full:
            run(measurement.MAG_LEVEL)
            v["smag"], v["cmag"] = sincos_q30(sat32(self._to_angle(x[5]) - C["PSI_DECL"]))
            run(measurement.MAG_FIELD_AXES)
            unexplained.append((heading, v["nu_f"]))
            rows += group_rows(heading.name, heading.scalars, v, C, _KERNELS)
        elif self.p.heading == "magnetometer":
            v["spsi"], v["cpsi"] = sincos_q30(sat32(self._to_angle(x[5])))
            run(measurement.MAG_BODY)
            run(measurement.MAG_AXIS, per_axis=True)
        else:
            rows += group_rows(heading.name, heading.scalars, v, C, _KERNELS) if full else []
            run(measurement.ENCODER)
            v[f"nu[{hb}]"] = self._wrap_m(v[f"nu[{hb}]"])
        return rows, [v[key] for key in self._nu], unexplained

    def _wrap_m(self, nu):
        """Wrap an encoder innovation (ENC format) to [-π, π)."""
        pi = self.C["PI_ENC"]
        two = 2 * pi
        if nu >= pi:
            nu -= two
        elif nu < -pi:
            nu += two
        return nu

    def _scalar_update(self, i, h, nu, group, delta):
        """Scalar ``i`` of ``group`` (a :class:`~codegen.fixedpoint.plan.MeasurementGroup`), its
        row ``h``, on ``delta`` and ``P~``; the states its row does not touch are never summed."""
        values = self._update_values(delta) | {_NU[i]: nu}
        self._fuse(values, i, h, group.keys)
        self._take_update(values, delta)

    def _scalar_row(self, i, h, nu, delta):
        """Scalar ``i``'s innovation (corrected for ``delta``), ``v = P~ h`` and ``s = hᵀ v + r``
        (:mod:`scalar_row`): what the C forms for each row, before the group's update."""
        values = self._update_values(delta) | {_NU[i]: nu}
        self._row(values, i, h)
        return values["innov"], [values[name] for name in _V], values["s"]

    def _scalar_gain(self, innov, v, s, kk, delta):
        """The update of one scalar of the group whose names are ``kk`` (:mod:`scalar_gain`), from
        its row: the gate, ``k = v / s``, ``delta += k innov`` and ``P~ -= k vᵀ``."""
        values = self._update_values(delta) | {"innov": innov, "s": s} | dict(zip(_V, v, strict=True))
        self._gain(values, kk)
        self._take_update(values, delta)

    def _covariance(self, names):
        """``P~``'s upper triangle by the C's ``names`` (``_P_CONDITION`` or ``_P_UPPER``)."""
        P = self.P
        return {name: P[j][m] for name, j, m in names}

    def _take_covariance(self, values, names):
        """``P~`` as a list run on its ``names`` left it in ``values``, both triangles."""
        P = self.P
        for name, j, m in names:
            P[j][m] = P[m][j] = values[name]

    def _update_values(self, delta):
        """The C's names of what the scalar updates read and set: ``ekf->P[e]``, ``delta[j]``."""
        return self._covariance(_P_UPPER) | dict(zip(_DELTA, delta, strict=True))

    def _take_update(self, values, delta):
        """``delta`` and ``P~`` as the scalar updates on ``values`` left them."""
        self._take_covariance(values, _P_UPPER)
        delta[:] = [values[name] for name in _DELTA]

    def _row(self, values, i, h):
        """Scalar ``i``'s row (:mod:`scalar_row`), its Jacobian row ``h``, on ``values``."""
        values |= {f"H[{i}][{c}]": h[c] for c in self.p.h_nz[i]}
        expressions.run(self._rows[i], values, self.C, self.p.sh, _KERNELS)

    def _fuse(self, values, i, h, kk):
        """Scalar ``i``, its row ``h``, of the group whose names are ``kk``, on ``values``."""
        self._row(values, i, h)
        self._gain(values, kk)

    def _gain(self, values, kk):
        """The gate, then ``1/s``, ``k``, ``delta`` and ``P~`` (:mod:`scalar_gain`) on ``values``."""
        if self._gated(values["innov"], values["s"], kk):
            return
        C, sh = self.C, self.p.sh
        _, inverse, gain, rank_one = self._gains[kk]
        expressions.run(inverse, values, C, sh, _KERNELS)
        expressions.run_each(gain, values, C, sh, _KERNELS, "j", range(9))
        expressions.run_over(rank_one, values, C, sh, _KERNELS, scalar_gain.UPPER)

    def _gated(self, innov, s, kk):
        """Whether ``innov² > gate² s`` (the formats of the group whose names are ``kk``): the
        scalar is then counted as rejected."""
        values = expressions.run(self._gains[kk][0], {"innov": innov, "s": s}, self.C, self.p.sh, _KERNELS)
        rejected = bool(values["fails"])
        self.rejected += int(rejected)
        return rejected

    def update(self, z):
        """Fuse one measurement vector (measurement formats); sequential scalar rank-one updates."""
        trig = self._trig()
        rows, nus, unexplained = self._h_and_H(trig, z)
        for group, nu in unexplained:  # no state moves them: s = r
            self._gated(nu, self.C[group.keys.r], group.keys)
        delta = [0] * 9
        if self.p.ekf_kind == "ekf":  # one scalar after another on the C's names
            values = self._update_values(delta) | {_NU[i]: nu for i, nu in enumerate(nus)}
            for gr, first in self.p.scalar_starts():
                for i in range(first, first + gr.scalars):
                    self._fuse(values, i, rows[i], gr.keys)
            self._take_update(values, delta)
            self._condition()
        else:
            for gr, first in self.p.group_starts():
                for i in range(first, first + gr.n):
                    self._steady_update(i - first, nus[i], gr, delta)
        sh = self.p.sh
        values = dict(zip(_X, self.x, strict=True)) | dict(zip(_DELTA, delta, strict=True)) | self._tables
        expressions.run_each(measurement.CORRECTION, values, self.C, sh, _KERNELS, "i", range(9))
        self.x[:] = [values[key] for key in _X]
        for j in (3, 4, 5):
            self.x[j] = self._wrap(self.x[j])

    def _steady_update(self, col, nu, gr, delta):
        """Constant-gain update: δ̃ += K̃[:, i] ν_i unless ν_i fails the gate (``col``: i within ``gr``)."""
        keys, sh, A = gr.keys, self.p.sh, self.A
        s = A[keys.sss][col]
        if self._gated(nu, s, keys):
            return
        for j in range(9):
            kk = A[keys.kss][j * gr.n + col]
            if kk != 0:  # a gain quantised to zero adds nothing: the C forms no product for it
                delta[j] = sat32(delta[j] + _mul(kk, nu, sh[keys.ksm]))

    def align(self, z):
        """Attitude from one accelerometer (and magnetometer) sample
        (:mod:`~codegen.fixedpoint.alignment`); atan2 by CORDIC."""
        sh, C = self.p.sh, self.C
        v = dict(zip(_Z, z, strict=False))
        expressions.run(alignment.LEVEL, v, C, sh, _KERNELS)
        if self.p.heading == "magnetometer":
            v["sphi"], v["cphi"] = sincos_q30(v["phi"])
            v["sth"], v["cth"] = sincos_q30(v["th"])
            expressions.run(alignment.HEADING_MAGNETOMETER, v, C, sh, _KERNELS)
        else:
            expressions.run(alignment.HEADING_ENCODER, v, C, sh, _KERNELS)
        expressions.run(alignment.STATE, v, C, sh, _KERNELS)
        self.x[3], self.x[4] = v["ekf->x[3]"], v["ekf->x[4]"]
        self.x[5] = self._wrap(v["psi"])
        self.aligned = True

    # ---- boundary -----------------------------------------------------------------------
    def level_measurement(self):
        """The measurement vector (measurement formats) of the rig level and at rest, heading 0."""
        _, accel, heading = self.p.groups  # in update order; the heading is MAG or ENC
        z = [0, 0, 0, 0, 0, -(1 << accel.fm)]  # gyro 0; the accelerometer, in g, feels -1 on z
        if self.p.heading == "magnetometer":
            return z + [rshift(m, 30 - heading.fm) for m in self.A["MAG_N"]]  # the local field, Q1.30 to M_MAG
        return [*z, 0]

    def convert(self, gyro, accel, heading):
        """Raw counts to measurement formats (the core's only unit conversion)."""
        sh, C = self.p.sh, self.C
        z = [_mul(g, C["GYRO_LSB"], sh["GYRO_LSB"]) for g in gyro]
        z += [_mul(a, C["ACC_LSB"], sh["ACC_LSB"]) for a in accel]
        if self.p.heading == "magnetometer":
            z += [_mul(m, C["MAG_LSB"], sh["MAG_LSB"]) for m in heading]
        else:
            z += [self._wrap_m(_mul(heading[0], C["ENC_LSB"], sh["ENC_LSB"]))]
        return z

    # ---- controller and mixer -----------------------------------------------------------
    def control(self, ref):
        """u = -K x_a per channel (:mod:`~codegen.fixedpoint.control_law`), clamped to the
        mixer's limits; returns (u_raw, u, e)."""
        sh, C = self.p.sh, self.C
        v = dict(zip(_X, self.x, strict=True))
        v |= {f"ref[{i}]": r for i, r in enumerate(ref)}
        v |= {f"g->k[{j}]": k for j, k in enumerate(self.k)}
        v |= {f"c->integ[{i}]": g for i, g in enumerate(self.integ)}
        for i, (error, law) in enumerate(self._law):
            expressions.run(error, v, C, sh, _KERNELS)
            if i == 2:
                v["err"] = self._wrap(v["err"])
            expressions.run(law, v, C, sh, _KERNELS)
        return tuple([v[f"{a}[{i}]"] for i in range(3)] for a in ("u_raw", "u", "e"))

    def mix(self, u):
        """Moments (U format) to rotor commands with roll/pitch priority over yaw
        (:mod:`~codegen.fixedpoint.mixer`).

        Returns (cmd uint16 ×4, achieved moments ×3, Ω_r in W format, saturation signs ×3).
        """
        sh, C = self.p.sh, self.C
        v = {f"u[{i}]": x for i, x in enumerate(u)} | self._yaw_sign
        expressions.run(mixer.HEAD, v, C, sh, _KERNELS)
        for room in self._room:
            expressions.run(room, v, C, sh, _KERNELS)
        expressions.run(mixer.YAW, v, C, sh, _KERNELS)
        expressions.run_each(mixer.ROTOR, v, C, sh, _KERNELS, "i", range(4))
        expressions.run(mixer.OUTPUT, v, C, sh, _KERNELS)
        cmd = [v[f"out->cmd[{i}]"] for i in range(4)]
        ach = [v[f"out->u_ach[{i}]"] for i in range(3)]
        return cmd, ach, v["out->omega_r"], [v[f"out->sat[{i}]"] for i in range(3)]

    def integrate(self, e, u_raw, u, mix_sat):
        """Anti-windup by conditional integration, then clamp to ±I_MAX
        (:mod:`~codegen.fixedpoint.integrator`).

        A channel is saturated upwards (+1) or downwards (-1) where the controller's own clamp
        to the moment limit or the mixer cut its demand.
        """
        sh, C, A = self.p.sh, self.C, self.A
        for i in range(3):
            index = {"i": i}
            v = {f"e[{i}]": e[i], f"u_raw[{i}]": u_raw[i], f"u[{i}]": u[i]}
            v |= {f"c->integ[{i}]": self.integ[i], f"g->i_max[{i}]": self.i_max[i]}
            expressions.run(integrator.INCREMENT, v, C, sh, _KERNELS, index)
            sat = v["sat"] or mix_sat[i]
            push = -A["KI_SIGN"][i] * v["inc"]  # sign of the change this increment makes to u
            if (sat > 0 and push > 0) or (sat < 0 and push < 0):
                continue
            self.integ[i] = expressions.run(integrator.UPDATE, v, C, sh, _KERNELS, index)[f"c->integ[{i}]"]

    # ---- one control period -------------------------------------------------------------
    def step(self, gyro, accel, heading, ref, armed):
        """One period: convert, align or predict, update, control, mix, integrate.

        Returns a dict of the outputs (integer units).
        """
        z = self.convert(gyro, accel, heading)
        if not self.aligned:
            self.align(z)
        else:
            self.predict()
        self.update(z)
        u_raw, u, e = self.control(ref)
        cmd, ach, omega_r, mix_sat = self.mix(u)
        if armed:
            self.integrate(e, u_raw, u, mix_sat)
        else:
            cmd, ach, omega_r = [0, 0, 0, 0], [0, 0, 0], 0
            self.integ = [0, 0, 0]
        self.u_ach, self.omega_r = ach, omega_r
        return {
            "cmd": cmd,
            "u": u,
            "u_ach": ach,
            "x": list(self.x),
            "integ": list(self.integ),
            "rejected": self.rejected,
        }


def operations_per_call(plan):
    """Operations of one ``predict`` and one ``update`` of the core of ``plan``, counted as the model
    runs them at level, at rest, with every scalar measurement accepted (:func:`count_operations`).

    Returns
    -------
    dict
        ``{"predict": Counter, "update": Counter, "scalar": Counter}``; ``scalar`` is the update of
        the scalar measurement whose row touches the most states (empty for the steady-state
        estimator).
    """
    core = FixedCore(plan)
    z = core.level_measurement()
    core.align(z)
    core.update(z)
    with count_operations() as predict:
        core.predict()
    with count_operations() as update:
        core.update(z)
    with count_operations() as scalar:
        if plan.ekf_kind == "ekf":  # the row touching the most states
            i = max(range(len(plan.h_nz)), key=lambda k: len(plan.h_nz[k]))
            group = next(g for g, first in plan.scalar_starts() if first <= i < first + g.scalars)
            core._scalar_update(i, [0] * 9, 0, group, [0] * 9)
    return {"predict": predict, "update": update, "scalar": scalar}
