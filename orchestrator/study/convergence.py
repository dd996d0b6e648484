"""The composite mode's section of the report: how fast its friction parameters approach
the plant's, and what excitation that needs (a reference that barely moves, the probe)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .experiment import PROBE, plant_alphas

__all__ = ["convergence_section"]

_ALPHAS = ("alpha0", "alpha3", "alpha4")
_WINDOW = 1.0  # s, the RMS window of the compensation error


def convergence_section(plt, out: Path, results: dict, data: dict, probe: dict | None) -> list[str]:
    """Markdown lines (and the PNGs in ``out``) for the composite mode, or nothing when it
    did not run. ``data[scenario][mode]`` are the recorded series, ``probe[mode]`` the probe's."""
    scenarios = [s for s in ("S2", "S3") if "composite" in data.get(s, {})]
    if not scenarios and not probe:
        return []
    lines = ["## Convergence of the composite mode", "",
             "The composite mode's estimates against the plant's friction parameters in the controller's "
             "coordinates (alpha_0 = sigma_0, alpha_3 = sigma_0 sigma_1 g_nominal / g, alpha_4 = sigma_1 + "
             "sigma_2: exact where the plant's g is the nominal one scaled, as in S2 and S3; in S3 the nominal "
             "h is kept, so the estimates settle at the fit of the nominal structure, not at these values). "
             "Shaded: the composite term acts.", ""]
    figures = []
    if scenarios:
        figures.append(_convergence(plt, results, data, scenarios))
    if probe and "composite" in probe:
        figures.append(_excitation(plt, results, data, probe))
    for fig, name, caption in figures:
        fig.tight_layout()
        fig.savefig(out / f"{name}.png", dpi=100)
        plt.close(fig)
        lines += [f"![{caption}]({name}.png)", "", f"*{caption}*", ""]
    return lines


def _truth(results: dict, scenario: str, reference: str, overrides: dict | None = None) -> tuple[float, float, float]:
    return plant_alphas(scenario, reference, {**results.get("overrides", {}), **(overrides or {})},
                        results.get("nominal"))


def _shade(ax, d) -> None:
    on = np.asarray(d["controller.composite_on"]) > 0.5
    t = np.asarray(d["time"])
    edges = np.flatnonzero(np.diff(np.r_[0, on.astype(int), 0]))
    for a, b in zip(edges[::2], edges[1::2]):
        ax.axvspan(t[a], t[min(b, len(t)) - 1], color="0.92", lw=0)


def _alpha_rows(axes, d, truth, label: str, fit: bool) -> None:
    for ax, name, true in zip(axes, _ALPHAS, truth):
        ax.plot(d["time"], np.asarray(d[f"controller.{name}_hat"]) / true, lw=1, label=f"{name}_hat {label}")
        if fit:
            ax.plot(d["time"], np.asarray(d[f"controller.{name}_fit"]) / true, lw=0.6, ls=":",
                    label=f"{name}_fit (least squares)")


def _compensation_error(d) -> tuple[np.ndarray, np.ndarray]:
    """RMS of T_f - T_f_hat over consecutive windows of _WINDOW seconds (centres, values)."""
    t = np.asarray(d["time"])
    e = np.asarray(d["plant.T_f"]) - np.asarray(d["controller.T_f_hat"])
    k = np.floor(t / _WINDOW).astype(int)
    n = np.bincount(k)
    keep = n > 0
    rms = np.sqrt(np.bincount(k, e * e)[keep] / n[keep])
    return (np.flatnonzero(keep) + 0.5) * _WINDOW, rms


def _convergence(plt, results, data, scenarios):
    fig, ax = plt.subplots(4, len(scenarios), sharex=True, figsize=(5 * len(scenarios), 9), squeeze=False)
    for col, s in enumerate(scenarios):
        truth = _truth(results, s, results["reference"])
        _shade(ax[0, col], data[s]["composite"])
        _alpha_rows(ax[:3, col], data[s]["composite"], truth, "composite", fit=True)
        if "ABFORO" in data[s]:
            _alpha_rows(ax[:3, col], data[s]["ABFORO"], truth, "ABFORO", fit=False)
        for a, name in zip(ax[:3, col], _ALPHAS):
            a.axhline(1.0, color="k", lw=0.8, ls="--")
            a.set_ylabel(f"{name} / plant's")
            a.legend(fontsize=7)
        for m in ("composite", "ABFORO", "oracle"):
            if m in data[s]:
                ax[3, col].semilogy(*_compensation_error(data[s][m]), lw=1, label=m)
        ax[3, col].set_ylabel(f"RMS T_f - T_f_hat [N m], {_WINDOW:g} s")
        ax[3, col].legend(fontsize=7)
        ax[0, col].set_title(f"{results['reference']} {s}")
        ax[-1, col].set_xlabel("time [s]")
    return fig, "convergence", (f"Convergence on {results['reference']}: the friction parameters (ratio to the "
                                "plant's) and the friction compensation error, composite against ABFORO and the oracle")


def _excitation(plt, results, data, probe):
    fig, ax = plt.subplots(3, 1, sharex=True, figsize=(8, 8))
    truth = _truth(results, PROBE["scenario"], PROBE["reference"], PROBE["overrides"])
    for m, d in probe.items():
        ax[0].plot(d["time"], (np.asarray(d["plant.q_true"]) - np.asarray(d["trajectory.q_d"])) * 1e3, lw=0.8, label=m)
    ax[0].set_ylabel("tracking error [mrad]")
    ax[0].legend(fontsize=8)
    for name, true in zip(_ALPHAS, truth):
        ax[1].plot(probe["composite"]["time"], np.asarray(probe["composite"][f"controller.{name}_hat"]) / true, lw=1,
                   label=f"{name}_hat")
    ax[1].axhline(1.0, color="k", lw=0.8, ls="--")
    ax[1].set_ylabel("composite / plant's")
    ax[1].legend(fontsize=8)
    ax[2].semilogy(probe["composite"]["time"], np.maximum(probe["composite"]["controller.excitation"], 1e-6), lw=1,
                   label="the probe")
    own = data.get(PROBE["scenario"], {}).get("composite")
    if own is not None:
        ax[2].semilogy(own["time"], np.maximum(own["controller.excitation"], 1e-6), lw=1,
                       label=f"{results['reference']} {PROBE['scenario']}")
    ax[2].axhline(1.0, color="k", lw=0.8, ls="--")
    ax[2].set_ylabel("excitation (>= 1: the term may act)")
    ax[2].legend(fontsize=8)
    ax[-1].set_xlabel("time [s]")
    return fig, "excitation", (f"What excitation the composite mode needs: {PROBE['text']}, {PROBE['scenario']} "
                               "(composite against ABFORO), and the information in the fit's weakest direction")
