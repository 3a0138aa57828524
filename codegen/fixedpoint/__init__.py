"""Fixed point: the integer kernel (:mod:`.kernels`), the plan of formats, constants and shifts
with its proofs (:mod:`.quantize`), the bit-exact model of the generated core
(:mod:`.bitexact`) and the double-precision pipeline both builds are measured against
(:mod:`.reference_core`)."""

from .bitexact import FixedCore
from .quantize import FixedPlan, QuantizationError, quantize

__all__ = ["FixedCore", "FixedPlan", "QuantizationError", "quantize"]
