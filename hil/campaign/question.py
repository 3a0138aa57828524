"""What a campaign asks, and the names that identify it on a shared cluster and on disk."""

import hashlib
import json
from dataclasses import asdict, dataclass

import numpy as np

from .uncertainty import Factor, draw

__all__ = ["Campaign", "Task"]


@dataclass(frozen=True)
class Task:
    """One run: sample ``index`` of the campaign, its factor values, and the controller's core."""

    index: int
    controller: str
    values: dict
    noise_seed: int


@dataclass(frozen=True)
class Campaign:
    """What a campaign flies; its JSON form is ``campaign.json``."""

    config: str  #: path of the rig spec, as given
    config_sha256: str
    scenario: str
    runs: int
    controllers: tuple
    factors: tuple  #: of :class:`~hil.campaign.uncertainty.Factor`
    seed: int
    numeric: str = "fixed"

    def to_json(self):
        d = asdict(self)
        d["controllers"] = list(self.controllers)
        d["factors"] = [asdict(f) for f in self.factors]
        return d

    @classmethod
    def from_json(cls, d):
        return cls(**{**d, "controllers": tuple(d["controllers"]), "factors": tuple(Factor(**f) for f in d["factors"])})

    def _question(self):
        d = self.to_json()
        d.pop("runs"), d.pop("config")
        return d

    def same_question(self, other):
        """True if ``other`` asks the same thing, its number of runs and the spec's path aside."""
        return self._question() == other._question()

    @property
    def question_id(self):
        """16 hex digits of the hash of the question: spec, scenario, controllers, factors, seed, numeric.

        Written into every result file; a file that carries another is not this campaign's.
        """
        text = json.dumps(self._question(), sort_keys=True, allow_nan=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def task_prefix(self, code, out):
        """The prefix of this campaign's task keys on a scheduler: the question, the code's hash and
        the output directory, so that campaigns that share a scheduler never share a result."""
        return hashlib.sha256(f"{self.question_id}\0{code}\0{out}".encode()).hexdigest()[:16]

    def sample(self, i, data):
        """Sample ``i``: its factor values and the plant's noise seed, from ``(seed, i)`` alone."""
        noise = int(np.random.SeedSequence([self.seed, i, 1]).generate_state(1)[0])
        return draw(self.factors, self.seed, i, data), noise

    def tasks(self, data):
        """Every run: each sample flown by every controller on the same values and noise (paired)."""
        out = []
        for i in range(self.runs):
            values, noise = self.sample(i, data)
            out += [Task(i, ctl, values, noise) for ctl in self.controllers]
        return out

    @property
    def redesigns(self):
        return any(f.name.startswith("design.") for f in self.factors)
