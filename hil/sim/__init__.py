"""Simulation: the nonlinear rig (:mod:`.plant`), the paper's scenarios and their criteria
(:mod:`.scenarios`), the drivers that fly a core against it (in-process through ctypes,
MAVLink lockstep, a serial board) and the scenario runs with their report (:mod:`.runs`)."""
