"""Flying the generated firmware: building it (:mod:`.build`), the nonlinear rig and the SITL and
HIL drivers (:mod:`.sim`), the boards and QEMU (:mod:`.targets`), identification of a rig from
its logs (:mod:`.identify`) and the command line (:mod:`.cli`)."""

import groundstation  # noqa: F401  (chooses MAVLink 2 framing before pymavlink's mavutil is imported)
