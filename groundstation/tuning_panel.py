"""The dashboard's tuning panel: an axis's weights, the predicted step of the new design beside the
one flying, then the upload.

Predict designs the rig again (:meth:`groundstation.tuning.Tuner.propose`): an infeasible design,
or one whose gains the build cannot take, is refused in its status line and nothing can be sent.
Only a design whose response is plotted can be applied; it goes to the vehicle through the
backend (:func:`groundstation.tuning.send_gains`), which verifies the echo of the set in force.
"""

import html
import math

from bokeh.layouts import column, row
from bokeh.models import Button, ColumnDataSource, Div, Select, TextInput
from bokeh.plotting import figure

from codegen.errors import LqigdgError
from codegen.tune import AXES

from .tuning import query_gains, send_gains

__all__ = ["TuningPanel"]

WEIGHTS = (("Q rate", "tune_q0"), ("Q angle", "tune_q1"), ("Q integral", "tune_q2"), ("R", "tune_r"), ("Rd", "tune_rd"))
STEP_S = 6.0  #: seconds of the predicted unit step plotted


class TuningPanel:
    """Widgets, plot and callbacks of one page's tuning panel (Bokeh's thread)."""

    def __init__(self, backend, tuner, *, even_armed=False):
        self.backend, self.tuner, self.even_armed = backend, tuner, even_armed
        self.kind = None  #: (controller, numeric) of the vehicle's build, once it has answered
        self.proposal = None  #: the design last predicted and plotted, the only one Apply sends
        self.proposal_kind = None  #: the (controller, numeric) it was designed for
        self.applied = None  #: set by the backend's thread when a set is in force: the panel redraws
        self.axis = Select(title="tune axis", value="roll", options=list(AXES), name="tune_axis", width=90)
        self.inputs = [TextInput(title=title, name=name, width=62) for title, name in WEIGHTS]
        self.predict_btn = Button(label="Predict", name="btn_tune_predict")
        self.apply_btn = Button(label="Apply gains", name="btn_tune_apply", button_type="warning", disabled=True)
        self.status = Div(name="tune_status", width=360, height=60)
        self.src = ColumnDataSource(data={"t": [], "flying": [], "new": []}, name="src_tune")
        fig = figure(
            title="predicted unit step: the loop that flies", width=360, height=200, tools="save", x_axis_label="s"
        )
        fig.line("t", "flying", source=self.src, color="#777", line_dash="dashed", legend_label="flying")
        fig.line("t", "new", source=self.src, color="#d62728", legend_label="new")
        fig.legend.location = "bottom_right"
        self.figure = fig
        self.axis.on_change("value", lambda _attr, _old, _new: self.load())
        self.predict_btn.on_click(self.predict)
        self.apply_btn.on_click(self.apply)
        if backend.replay or tuner is None:
            for w in (self.axis, *self.inputs, self.predict_btn, self.apply_btn):
                w.disabled = True
            why = "replay: nothing to tune" if backend.replay else "start the ground station with --spec to tune"
            self.status.text = why
        else:
            self.load()
        self._asked = False  #: the vehicle has been asked which set is in force

    def layout(self):
        return column(
            Div(text="<b>tuning</b>"),
            row(self.axis, *self.inputs),
            row(self.predict_btn, self.apply_btn),
            self.status,
            self.figure,
        )

    # ---- Bokeh's thread -------------------------------------------------------------------
    def load(self):
        """The axis's weights in force in the inputs, the flying design's step on the plot."""
        w = self.tuner.weights(self.axis.value)
        for box, value in zip(self.inputs, [*w["Q"], w["R"], w["Rd"]], strict=True):
            box.value = f"{value:g}"
        t, y = self._step(self.tuner.flying)
        self.src.data = {"t": t, "flying": y, "new": [math.nan] * len(t)}
        self.proposal = None
        self.apply_btn.disabled = True

    def refresh(self):
        """Called by the page's refresh: ask the vehicle which set flies once it is heard, and
        redraw once a set has gone in force."""
        if (
            not self._asked
            and self.tuner is not None
            and not self.backend.replay
            and ("HEARTBEAT" in self.backend.store.latest)
        ):
            self._asked = True
            self.backend.submit("gains query", self._query)
        if self.applied is not None:
            self.applied = None
            self.load()

    def predict(self):
        axis = self.axis.value
        try:
            values = [float(box.value) for box in self.inputs]
        except ValueError:
            self._refuse(f"{axis}: every weight must be a number")
            return
        controller, numeric = self.kind or ("game", "fixed")
        try:
            p = self.tuner.propose({axis: {"Q": values[:3], "R": values[3], "Rd": values[4]}}, controller, numeric)
        except LqigdgError as e:
            self._refuse(str(e))
            return
        t, y = self._step(p)
        self.src.data = {"t": t, "flying": self.src.data["flying"], "new": y}
        new, old = p.predicted(controller)[axis], self.tuner.flying.predicted(controller)[axis]
        self.status.text = (
            f"{html.escape(axis)}: set {p.gains.set_id:08x} predicted {_metrics(new)}; flying {_metrics(old)}"
        )
        self.proposal, self.proposal_kind = p, (controller, numeric)
        self.apply_btn.disabled = False

    def apply(self):
        p = self.proposal
        if p is None:
            return
        self.apply_btn.disabled = True
        kind = self.proposal_kind
        self.backend.submit(f"gains {p.gains.set_id:08x}", lambda link: self._upload(link, p, kind))

    def _refuse(self, why):
        self.status.text = f"<b style='color:#d62728'>refused</b>: {html.escape(why)}"
        self.src.data = {
            "t": self.src.data["t"],
            "flying": self.src.data["flying"],
            "new": [math.nan] * len(self.src.data["t"]),
        }
        self.proposal = None
        self.apply_btn.disabled = True

    def _step(self, proposal):
        controller = (self.kind or ("game", "fixed"))[0]
        t, y = proposal.step_response(controller, STEP_S)
        return t.tolist(), y[:, AXES.index(self.axis.value)].tolist()

    # ---- the backend's thread -------------------------------------------------------------
    def _query(self, link):
        a = query_gains(link)
        self.kind = (a.controller, a.numeric)
        return f"set {a.gains.set_id:08x} ({a.numeric} {a.controller} build)"

    def _upload(self, link, proposal, kind):
        if self.kind is None:
            self._query(link)
        if kind != self.kind:
            raise ValueError(
                f"designed for a {kind[1]} {kind[0]} build, the vehicle runs a {self.kind[1]} "
                f"{self.kind[0]} one: predict again"
            )
        answer = send_gains(link, self.tuner.spec.hash, proposal.gains, even_armed=self.even_armed)
        self.tuner.adopt(proposal)
        self.applied = proposal
        return f"set {answer.gains.set_id:08x} in force"


def _metrics(p):
    s, m = p["step"], p["margins"]
    return (
        f"{s['overshoot_pct']:.1f} % overshoot, settles in {s['settling_time_2pct']:.2f} s, "
        f"phase margin {m['phase_margin_deg']:.1f}°, "
        f"gain margin {m['gm_up_db']:+.1f}/{m['gm_down_db']:+.1f} dB"
    )
