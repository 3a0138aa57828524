"""MAVLink 2 signature check in the order that keeps a forged frame harmless: verify the
signature first, then advance the stream's timestamp.

pymavlink 2.4.50's ``MAVLink.check_signature`` stores the stream timestamp *before* it
compares the signature (the timestamp fix of pymavlink PR #1087 put the update above the
check). One frame with the vehicle's ids, a bad signature and a timestamp a year ahead then
makes every genuine frame "old", and the ground station goes blind. :func:`verify_first`
installs this check on a connection's parser instead (docs/safety.md).
"""

import hashlib
import struct
import types

__all__ = ["check_signature", "verify_first"]

NEW_STREAM_WINDOW = 6000 * 1000  # 10 µs units: a new stream may start at most a minute in the past


def check_signature(mav, msgbuf, src_system, src_component):
    """True if ``msgbuf`` (a signed MAVLink 2 frame) carries a valid signature with a timestamp
    newer than its stream's; only then is the stream's timestamp advanced."""
    signing = mav.signing
    h = hashlib.sha256()
    h.update(signing.secret_key)
    h.update(msgbuf[:-6])
    if h.digest()[:6] != bytes(msgbuf[-6:]):
        return False
    tlow, thigh = struct.unpack("<IH", bytes(msgbuf[-12:-6]))
    timestamp = tlow + (thigh << 32)
    stream = (msgbuf[-13], src_system, src_component)
    if stream in signing.stream_timestamps:
        if timestamp <= signing.stream_timestamps[stream]:
            return False  # a replay, or an old frame
    elif timestamp + NEW_STREAM_WINDOW < signing.timestamp:
        return False
    signing.stream_timestamps[stream] = timestamp
    signing.timestamp = max(signing.timestamp, timestamp)
    return True


def verify_first(mav):
    """Make the pymavlink parser ``mav`` use :func:`check_signature`."""
    mav.check_signature = types.MethodType(check_signature, mav)
