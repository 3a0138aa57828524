"""The campaign's one error type, importable without Dask or Arrow."""

from codegen.errors import LqigdgError

__all__ = ["CampaignError"]


class CampaignError(LqigdgError):
    """A campaign that cannot start: bad arguments, an unreachable scheduler, another campaign's directory."""
