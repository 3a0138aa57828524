"""Building: one toolchain table (:mod:`.toolchain`), the firmware of every target
(:mod:`.firmware`), the core as a host library for ctypes (:mod:`.corelib`) and the libFuzzer
harness (:mod:`.fuzz`)."""

from .firmware import build_firmware, mavlink_headers

__all__ = ["build_firmware", "mavlink_headers"]
