"""A MAVSDK user's session against a vehicle on udpin://127.0.0.1:PORT; prints what it saw as JSON.

Run as its own process (MAVSDK's C++ core lives in it): ``python mavsdk_session.py PORT``.
"""

import json
import sys
import time

from mavsdk import ComponentType, Configuration, Mavsdk, MavsdkError
from mavsdk.plugins.action import Action
from mavsdk.plugins.info import Info
from mavsdk.plugins.offboard import Attitude, Offboard
from mavsdk.plugins.param import Param
from mavsdk.plugins.telemetry import FlightMode, Telemetry


def _until(fn, timeout):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if fn():
            return True
        time.sleep(0.1)
    return False


def _error(fn, *args):
    t0 = time.monotonic()
    try:
        fn(*args)
    except MavsdkError as e:
        return {"error": str(e).split(";")[0].strip(), "seconds": time.monotonic() - t0}
    return {"error": None, "seconds": time.monotonic() - t0}


def main(port):
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
    system = sdk.first_autopilot(15.0)
    out = {"discovered": system is not None}
    if system is None:
        print(json.dumps(out))
        return
    tel, info, param = Telemetry(system), Info(system), Param(system)
    action, offboard = Action(system), Offboard(system)
    out["armable"] = _until(lambda: tel.health().is_armable, 10.0)
    h = tel.health()
    out["health"] = {k: bool(getattr(h, k)) for k in vars(h) if k.startswith("is_")}
    v = info.get_version()
    out["version"] = [v.flight_sw_major, v.flight_sw_minor, v.flight_sw_patch]
    out["uid"] = info.get_identification().legacy_uid
    out["mode_disarmed"] = FlightMode(tel.flight_mode()).name
    out["params"] = sorted(p.name for p in param.get_all_params().float_params)
    out["set_in_range"] = _error(param.set_param_float, "SR_SERVO", 20.0)
    out["read_back"] = param.get_param_float("SR_SERVO")
    out["set_out_of_range"] = _error(param.set_param_float, "SR_SERVO", 1e6)
    out["set_unknown"] = _error(param.set_param_float, "NO_SUCH_PARAM", 1.0)
    out["arm"] = _error(action.arm)
    _until(lambda: tel.armed(), 3.0)
    out["mode_armed"] = FlightMode(tel.flight_mode()).name
    offboard.set_attitude(Attitude(0.0, 10.0, 0.0, 0.5))
    out["offboard_start"] = _error(offboard.start)
    _until(lambda: abs(tel.attitude_euler().pitch_deg - 10.0) < 1.0, 10.0)  # the rig at the set-point
    out["mode_offboard"] = FlightMode(tel.flight_mode()).name
    out["pitch_offboard"] = tel.attitude_euler().pitch_deg
    out["offboard_stop"] = _error(offboard.stop)
    _until(lambda: FlightMode(tel.flight_mode()).name != "OFFBOARD", 3.0)
    out["mode_after_stop"] = FlightMode(tel.flight_mode()).name
    out["disarm"] = _error(action.disarm)
    _until(lambda: not tel.armed(), 3.0)
    out["armed_after_disarm"] = bool(tel.armed())
    out["mode_after_disarm"] = FlightMode(tel.flight_mode()).name
    print(json.dumps(out), flush=True)
    sdk.destroy()


if __name__ == "__main__":
    main(int(sys.argv[1]))
