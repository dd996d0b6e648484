"""What the page shows by default, and the columns the scope derives from recorded ones.

A view is one chart; each of its series names the columns it may come from, first
found first (a HIL log has ``plant.lateness``; the live HIL stream also has
``hil.lateness`` whatever was recorded; a shadow-plant replay has ``model.q``). A view
none of whose columns a run has is not shown for that run. Any other recorded variable
is picked on the page and gets a chart of its own.
"""
from __future__ import annotations

import numpy as np

__all__ = ["VIEWS", "DERIVED", "derive", "decimation_modes", "rig_conventions"]


def _series(names, label, scale=1.0):
    return {"names": list(names), "label": label, "scale": scale}


VIEWS = [
    {"id": "position", "title": "position", "unit": "rad",
     "series": [_series(["trajectory.q_d"], "q_d"), _series(["plant.q", "rig.q"], "q"),
                _series(["model.q"], "model q")]},
    {"id": "error", "title": "tracking error q - q_d", "unit": "mrad",
     "series": [_series(["error_mrad"], "q - q_d"), _series(["residual"], "rig q - model q", 1e3)]},
    {"id": "command", "title": "command", "unit": "N m", "series": [_series(["controller.u"], "u")]},
    {"id": "estimates", "title": "friction and disturbance estimates", "unit": "N m",
     "series": [_series(["controller.T_f_hat"], "T_f_hat"), _series(["estimator.T_d_hat"], "T_d_hat")]},
    {"id": "timing", "title": "loop timing", "unit": "ms",
     "series": [_series(["hil.lateness", "plant.lateness"], "lateness", 1e3),
                _series(["hil.cycle"], "cycle (sample in -> command out)", 1e3)]},
    {"id": "histogram", "title": "lateness histogram", "unit": "samples", "render": "histogram",
     "series": [_series(["hil.lateness", "plant.lateness"], "lateness", 1e3)]},
    {"id": "counts", "title": "missed deadlines and lost samples", "unit": "count",
     "series": [_series(["hil.misses", "plant.misses"], "misses"), _series(["plant.lost"], "lost")]},
    {"id": "status", "title": "rig status bits", "unit": "", "render": "bits",
     "series": [_series(["plant.status"], "status")]},
]



def rig_conventions() -> dict:
    """The rig's status bits by name and the lateness histogram's bin edges, from the
    hardware adapter (which checks those bits and reports that histogram)."""
    try:
        from hardware.adapter import HISTOGRAM_EDGES_MS, RigStatus
    except ImportError:  # the hardware package is not there: plain bit numbers, no bins
        return {"status_bits": {f"bit {b}": 1 << b for b in range(4)}, "histogram_edges_ms": []}
    return {"status_bits": {flag.name.lower().replace("_", " "): int(flag) for flag in RigStatus},
            "histogram_edges_ms": list(HISTOGRAM_EDGES_MS)}

#: derived column -> (the columns it needs, what it is)
DERIVED = {"error_mrad": (("plant.q", "trajectory.q_d"), "(plant.q - trajectory.q_d) x 1000, mrad")}


def derive(names: list[str], rows: np.ndarray) -> tuple[list[str], np.ndarray]:
    """The derived columns this run has (names, and their values for ``rows``)."""
    index = {n: i for i, n in enumerate(names)}
    out_names, out = [], []
    for name, (needs, _) in DERIVED.items():
        if name not in index and all(n in index for n in needs):
            q, q_d = (rows[:, index[n]] for n in needs)
            out_names.append(name)
            out.append((q - q_d) * 1e3)
    values = np.column_stack(out) if out else np.empty((len(rows), 0))
    return out_names, values


def decimation_modes(names: list[str]) -> tuple[list[int], list[int]]:
    """Columns shown as the maximum over a display bucket (timing: a spike is never
    hidden) and as the bitwise or (status: a bit set for one sample still shows); every
    other column shows the bucket's last sample, a row of the recorded run itself."""
    maxed = [i for i, n in enumerate(names) if n in ("hil.lateness", "hil.cycle", "plant.lateness")]
    ored = [i for i, n in enumerate(names) if n == "plant.status"]
    return maxed, ored
