"""Design: the per-channel LQ differential game with integral action, its LQR baseline and analysis.

Read in order: :mod:`.augment` (integral augmentation, eq 34), :mod:`.discretize` (the
sampled-data cost, Van Loan), :mod:`.game` (game and LQR Riccati solvers with their checks),
:mod:`.channels` (one channel's design, feasibility and the searches for γ* and Ts max),
:mod:`.analysis` (margins, H∞ attenuation, step metrics), :mod:`.report` (text and JSON).
"""

from .channels import ChannelDesign, ChannelProblem, Design, design, design_channel

__all__ = ["ChannelDesign", "ChannelProblem", "Design", "design", "design_channel"]
