"""A run's summary (issue 29's item 3): at ``done`` or ``stopped``, what the run did against what
Apply predicted for it: its duration, the measured tracking error (mean and max, the FBG tip
against the reference, the loop's ``error_mm``), the prediction Apply made (the model's, and
the testbed preview's when it ran), the closest approach of the measured backbone to each
obstacle, the largest tension and tip force, and the alarms (warning and error events) during
it. The console tallies it from the snapshots it receives (decimated: ~30 a second, what the
page plots); the recording's session metadata keeps it (``run_summary``, JSON), the sessions
table shows it, ``tendril replay --json`` prints it."""

from typing import NotRequired

import numpy as np
from typing_extensions import TypedDict

from server.plan_tables import ObstacleTable
from server.rt.protocol import JsonObject, Snapshot

__all__ = ["RunSummary", "RunTally", "summary_line"]


class RunSummary(TypedDict):
    """What a run did (mm, s, N), and what Apply predicted for it."""

    end: str  # the state it ended in: done, stopped, fault
    mode: str
    duration_s: float  # run time at its end (the path and its dwells; less when stopped)
    samples: int  # snapshots tallied
    mean_error_mm: float | None
    max_error_mm: float | None
    #: Apply's prediction: the max tracking error it accepted the path on (the testbed's when it
    #: ran, else the model's), and the model's alone
    predicted_max_error_mm: float | None
    model_predicted_max_error_mm: float | None
    predicted_mean_error_mm: NotRequired[float]  # the testbed preview's
    #: per obstacle (by name): the measured backbone's least distance to its surface (< 0: in)
    closest_mm: dict[str, float]
    max_tension_N: float | None
    max_tip_force_N: float | None
    alarms: list[str]  # the warning and error events during the run (at most 20)
    alarm_count: int


class RunTally:
    """The run being tallied, from arm to its end (``close``)."""

    def __init__(self, mode: str, prediction: JsonObject | None) -> None:
        self.mode = mode
        self.prediction = prediction or {}
        self.n, self.err_sum, self.err_max = 0, 0.0, 0.0
        self.closest: dict[str, float] = {}
        self.tension_max: float | None = None
        self.force_max: float | None = None
        self.alarms: list[str] = []
        self.alarm_count = 0
        self.t_run_s = 0.0
        self.closed: RunSummary | None = None

    def add(self, snap: Snapshot, obstacles: dict[str, ObstacleTable]) -> None:
        """A snapshot of the run (state ``running``)."""
        self.t_run_s = max(self.t_run_s, float(snap.get("t_run_s", 0.0)))
        if (e := snap.get("error_mm")) is not None:
            err = float(np.linalg.norm(e))
            self.n += 1
            self.err_sum += err
            self.err_max = max(self.err_max, err)
        if (t := snap.get("tension_N")) is not None and len(t):
            self.tension_max = max(self.tension_max or 0.0, max(t))
        if (f := snap.get("tip_force_N")) is not None:
            mag = float(np.linalg.norm(f))
            self.force_max = max(self.force_max or 0.0, mag)
        back = snap.get("measured_xz")
        if back and obstacles:
            pts = np.array(back, dtype=float)
            for oid, ob in obstacles.items():
                c = np.array(ob["center_mm"], dtype=float)
                d = float(np.min(np.hypot(*(pts - c).T))) - float(ob["radius_mm"])
                name = ob.get("name") or oid
                self.closest[name] = min(self.closest.get(name, d), d)

    def alarm(self, message: str) -> None:
        """A warning or error event during the run."""
        self.alarm_count += 1
        if len(self.alarms) < 20:
            self.alarms.append(message)

    def close(self, end: str, t_run_s: float | None = None) -> RunSummary:
        """The summary of the run, ended in state ``end``."""
        if self.closed is not None:
            return self.closed
        p = self.prediction
        pred = p.get("predicted_max_error_mm")
        model = p.get("model_predicted_max_error_mm")
        out = RunSummary(
            end=end,
            mode=self.mode,
            duration_s=round(max(self.t_run_s, t_run_s or 0.0), 3),
            samples=self.n,
            mean_error_mm=round(self.err_sum / self.n, 4) if self.n else None,
            max_error_mm=round(self.err_max, 4) if self.n else None,
            predicted_max_error_mm=float(pred) if isinstance(pred, int | float) else None,
            model_predicted_max_error_mm=float(model) if isinstance(model, int | float) else None,
            closest_mm={k: round(v, 3) for k, v in self.closest.items()},
            max_tension_N=None if self.tension_max is None else round(self.tension_max, 3),
            max_tip_force_N=None if self.force_max is None else round(self.force_max, 4),
            alarms=list(self.alarms),
            alarm_count=self.alarm_count,
        )
        tb = p.get("testbed_preview")
        if isinstance(tb, dict) and isinstance(tb.get("predicted_mean_error_mm"), int | float):
            out["predicted_mean_error_mm"] = float(tb["predicted_mean_error_mm"])
        self.closed = out
        return out


def summary_line(s: RunSummary) -> str:
    """The summary in one line, as the event log and the page's status say it."""
    parts = [f"{s['end']} after {s['duration_s']:.1f} s ({s['mode']})"]
    if s["max_error_mm"] is not None and s["mean_error_mm"] is not None:
        err = f"tracking error mean {s['mean_error_mm']:.2f} / max {s['max_error_mm']:.2f} mm"
        if s["predicted_max_error_mm"] is not None:
            err += f" (Apply predicted max {s['predicted_max_error_mm']:.2f} mm)"
        parts.append(err)
    if s["closest_mm"]:
        near = ", ".join(f"{k} {v:.1f} mm" for k, v in sorted(s["closest_mm"].items()))
        parts.append(f"closest approach {near}")
    n = s["alarm_count"]
    parts.append("no alarms" if n == 0 else f"{n} alarm{'s' if n > 1 else ''}")
    return "; ".join(parts)
