"""The identification experiment plan (docs/identification.md), declared once: what the tests,
the benchmark, ``lqigdg sitl --scenario identify`` and a lab's ground station fly."""

from dataclasses import dataclass

from groundstation.profiles import make_profile

__all__ = ["DURATION", "PLAN", "VALIDATION", "Experiment"]

DURATION = 15.0  #: s per experiment


@dataclass(frozen=True)
class Experiment:
    """One closed-loop experiment: a ground-station profile and what it excites."""

    number: int
    profile: str
    axes: str
    amplitude_deg: float
    freq: float
    excites: str

    def reference(self):
        """The set-point profile, a function of time (s) to [roll, pitch, yaw] (rad)."""
        return make_profile(
            self.profile, axes=self.axes, amplitude_deg=self.amplitude_deg, freq=self.freq, duration=DURATION
        )

    def gcs_arguments(self):
        """The ``lqigdg gcs`` options that fly it."""
        return (
            f"--profile {self.profile} --axes {self.axes} --amplitude {self.amplitude_deg:g} "
            f"--freq {self.freq:g} --duration {DURATION:g}"
        )


PLAN = (
    Experiment(1, "chirp", "roll", 15.0, 0.3, "α3"),
    Experiment(2, "chirp", "pitch", 15.0, 0.3, "β3"),
    Experiment(3, "chirp", "yaw", 30.0, 0.3, "γ2 (and Ω_r for α2, β2)"),
    Experiment(4, "multisine", "all", 15.0, 0.3, "α1, β1, γ1, α2, β2"),
)

#: flown after the plan and never fitted: the fit predicts it (``lqigdg identify --validate``)
VALIDATION = Experiment(5, "prbs", "all", 10.0, 1.0, "nothing: the validation flight, predicted, never fitted")
