"""Attitude conversions: ZYX Euler angles (roll, pitch, yaw in rad) and MAVLink's ``[w, x, y, z]``
quaternions, both ways, through scipy's :class:`~scipy.spatial.transform.Rotation` (the one
implementation the project's Python uses; the firmware uses MAVLink's own C helpers)."""

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = ["euler_to_quaternion", "quaternion_to_euler"]


def euler_to_quaternion(roll, pitch, yaw):
    """Unit quaternion ``[w, x, y, z]`` of ZYX Euler angles (rad)."""
    x, y, z, w = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()
    return [float(w), float(x), float(y), float(z)]


def quaternion_to_euler(q0, q1, q2, q3):
    """ZYX Euler angles ``(roll, pitch, yaw)`` (rad) of quaternions ``[w, x, y, z]``, vectorised
    over arrays of equal length (the inverse of :func:`euler_to_quaternion`)."""
    q = np.column_stack(np.broadcast_arrays(*(np.atleast_1d(np.asarray(v, dtype=float)) for v in (q1, q2, q3, q0))))
    if len(q) == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    yaw, pitch, roll = Rotation.from_quat(q).as_euler("ZYX").T
    return roll, pitch, yaw
