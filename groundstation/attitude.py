"""Attitude conversions: ZYX Euler angles (roll, pitch, yaw in rad) and MAVLink's ``[w, x, y, z]``
quaternions, both ways: to a quaternion by the product of the three elementary rotations' half
angles (a set-point is sent every period of a chirp, where scipy's general path costs 0.1 ms a
call), back through scipy's :class:`~scipy.spatial.transform.Rotation`, vectorised (the firmware
uses MAVLink's own C helpers)."""

import math

import numpy as np

__all__ = ["euler_to_quaternion", "quaternion_to_euler"]


def euler_to_quaternion(roll, pitch, yaw):
    """Unit quaternion ``[w, x, y, z]`` of ZYX Euler angles (rad): ``q(ψ, z) ⊗ q(θ, y) ⊗ q(φ, x)``,
    the sign scipy's ``Rotation.from_euler("ZYX", …)`` gives."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]


def quaternion_to_euler(q0, q1, q2, q3):
    """ZYX Euler angles ``(roll, pitch, yaw)`` (rad) of quaternions ``[w, x, y, z]``, vectorised
    over arrays of equal length (the inverse of :func:`euler_to_quaternion`)."""
    from scipy.spatial.transform import Rotation

    q = np.column_stack(np.broadcast_arrays(*(np.atleast_1d(np.asarray(v, dtype=float)) for v in (q1, q2, q3, q0))))
    if len(q) == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    yaw, pitch, roll = Rotation.from_quat(q).as_euler("ZYX").T
    return roll, pitch, yaw
