"""Ground station: MAVLink link, telemetry store, commands, set-point profiles, signing keys,
recording, the dashboard and the headless command line.

MAVLink 2 framing is chosen here, once, before any module imports pymavlink's ``mavutil``
(which reads ``MAVLINK20`` when it is first imported). Every MAVLink user of the project
imports this package first.
"""

import os

os.environ.setdefault("MAVLINK20", "1")
