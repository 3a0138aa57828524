"""Ground station: MAVLink link, telemetry store, commands, recording (see issue 5)."""
