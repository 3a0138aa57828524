"""Plant simulator, SITL and HIL loops (see issues 4 and 6)."""
