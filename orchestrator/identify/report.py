"""What ``identify`` writes: parameters.json, fit.json, controller.ssv, plant.ssv, report.md
and its figures (stribeck.png, presliding.png, residuals.png)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from fmus.models.friction import LuGreParams
from fmus.models.plant import VariationParams

from orchestrator.cosim.ssp import ssv_document

from .static import static_map

__all__ = ["write_outputs", "format_estimates", "UNITS"]

UNITS = {name: fp.spec.unit for name, fp in LuGreParams.flat_params().items()}
#: the plant's variation at its defaults in plant.ssv (scale factors 1, no drift), so that the
#: identified values are the plant's true friction
NO_VARIATION = {name: fp.default for name, fp in VariationParams.flat_params().items()}


def format_estimates(result) -> str:
    """The estimates with their 95 % intervals, one per line."""
    lines = [f"{'parameter':9s} {'estimate':>11s}   {'95 % interval':27s} unit"]
    for k, v in result.parameters.items():
        lo, hi = result.intervals[k]
        lines.append(f"{k:9s} {v:11.5g}   [{lo:11.5g}, {hi:11.5g}]  {UNITS[k]}")
    return "\n".join(lines)


def write_outputs(result, out: Path) -> dict[str, Path]:
    out.mkdir(parents=True, exist_ok=True)
    files = {"parameters": out / "parameters.json", "fit": out / "fit.json",
             "controller": out / "controller.ssv", "plant": out / "plant.ssv", "report": out / "report.md"}
    files["parameters"].write_text(json.dumps(result.parameters, indent=2) + "\n")
    files["fit"].write_text(json.dumps(fit_document(result), indent=2) + "\n")
    files["controller"].write_bytes(ssv_document("identified", dict(result.parameters)))
    plant = {**result.parameters, **NO_VARIATION}
    files["plant"].write_bytes(ssv_document("identified", plant))
    figures = write_figures(result, out)
    files.update(figures)
    files["report"].write_text(report_text(result, figures))
    if result.record is not None and (out / "experiment.csv").exists():
        files["recording"] = out / "experiment.csv"
    return files


def fit_document(result) -> dict:
    st, pre, pts, data = result.static, result.presliding, result.points, result.data
    return {
        "parameters": result.parameters,
        "ci95": {k: list(v) for k, v in result.intervals.items()},
        "std": result.std,
        "units": UNITS,
        "methods": result.methods,
        "seed": result.seed,
        "J_assumed": result.J,
        "T_offset": result.T_offset,
        "warnings": result.warnings,
        "static": {
            "guess": st.guess, "fit": st.values, "std_jacobian": st.std_jacobian, "std_bootstrap": st.std_bootstrap,
            "chi2_reduced": st.chi2_reduced, "bootstrap_refits": st.bootstrap,
            "points": [{"v_ref": float(a), "v": float(b), "T": float(c), "se": float(d)}
                       for a, b, c, d in zip(pts.v_ref, pts.v, pts.T, pts.se)],
            "even_parts": [float(x) for x in st.pairs.T_even],
        },
        "presliding": {
            "guess": pre.guess, "std_parts": pre.std_parts, "offset": pre.offset, "load_torque": pre.load,
            "residual_rms": pre.residual_rms,
            "encoder_resolution": data.resolution, "torque_amplitude": data.amplitude,
            "max_bristle_load": pre.max_load, "dln_sigma_dln_J": pre.sensitivity_J, "evaluations": pre.nfev,
            "tones_hz": [f for f, _, _ in data.tones],
        },
        "experiment": {**result.record.params.flat(), "duration_s": result.record.plan.duration},
    }


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def write_figures(result, out: Path) -> dict[str, Path]:
    plt = _plt()
    files = {}
    for name, draw in (("stribeck", _stribeck), ("presliding", _presliding), ("residuals", _residuals)):
        fig = draw(plt, result)
        files[name] = out / f"{name}.png"
        fig.savefig(files[name], dpi=110)
        plt.close(fig)
    return files


def _stribeck(plt, result):
    pts, p, off = result.points, result.parameters, result.T_offset
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    speed = np.geomspace(np.abs(pts.v).min() * 0.7, np.abs(pts.v).max() * 1.3, 300)
    args = (p["T_c"], p["T_s"], p["q_dot_s"], p["sigma_2"])
    for d, marker, label in ((1, "o", "+ direction"), (-1, "s", "- direction")):
        sel = np.sign(pts.v_ref) == d
        ax[0].errorbar(np.abs(pts.v[sel]), d * (pts.T[sel] - off), yerr=1.96 * pts.se[sel], fmt=marker, ms=4,
                       mfc="none", capsize=2, label=f"measured, {label} (95 %)")
        ax[1].errorbar(pts.v[sel], pts.T[sel] - off, yerr=1.96 * pts.se[sel], fmt=marker, ms=4, mfc="none",
                       capsize=2, label=f"measured, {label}")
    ax[0].plot(speed, static_map(speed, *args), "k-", lw=1, label="fitted g(v) + sigma_2 v")
    ax[0].axvline(p["q_dot_s"], color="0.6", ls=":", label="q_dot_s")
    ax[0].set(xscale="log", xlabel="|v| [rad/s]", ylabel="|T_f| [N m]", title="Stribeck curve, both directions")
    for d in (1, -1):
        ax[1].plot(d * speed, static_map(d * speed, *args), "k-", lw=1,
                   label="fitted g(v) sgn(v) + sigma_2 v" if d > 0 else None)
    ax[1].set_xscale("symlog", linthresh=float(speed[0]))
    decades = 10.0 ** np.arange(np.ceil(np.log10(speed[0])), np.floor(np.log10(speed[-1])) + 1)
    ax[1].set_xticks(np.concatenate([-decades[::-1], [0.0], decades]))
    ax[1].set(xlabel="v [rad/s]", ylabel="T_f - T_off [N m]", title="static map (signed)")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    fig.tight_layout()
    return fig


def _presliding(plt, result):
    data, pre = result.data, result.presliding
    counts = data.resolution or 1.0
    fig, ax = plt.subplots(3, 1, sharex=True, figsize=(10, 7), gridspec_kw={"height_ratios": [1, 2, 1]})
    ax[0].plot(data.t, data.u, lw=0.7)
    ax[0].set_ylabel("u_applied [N m]")
    ax[1].step(data.t, data.y / counts, where="post", lw=0.8, label="measured (encoder)")
    ax[1].plot(data.t, pre.y_fit / counts, lw=1, label="fitted LuGre model")
    ax[1].set_ylabel("q - q(t0) [counts]")
    ax[1].legend(fontsize=8)
    ax[2].plot(data.t, (data.y - pre.y_fit) / counts, lw=0.6)
    ax[2].set(ylabel="residual [counts]", xlabel="time [s]")
    for a in ax:
        a.grid(alpha=0.3)
    ax[0].set_title("pre-sliding torque tests: steps, then sines (sigma_0, sigma_1)")
    fig.tight_layout()
    return fig


def _residuals(plt, result):
    st, data, pre = result.static, result.data, result.presliding
    fig, ax = plt.subplots(1, 2, figsize=(11, 3.8))
    ax[0].plot(st.pairs.speed, st.residuals, "o", mfc="none", label="odd part of each +-v pair")
    ax[0].axhline(0.0, color="k", lw=0.8)
    ax[0].set(xscale="log", xlabel="|v| [rad/s]", ylabel="(T_odd - model) / se",
              title=f"static fit residuals (reduced chi-square {st.chi2_reduced:.2g})")
    ax[0].legend(fontsize=8)
    counts = data.resolution or 1.0
    ax[1].hist((data.y - pre.y_fit) / counts, bins=60)
    ax[1].set(xlabel="residual [counts]", ylabel="samples", title="pre-sliding fit residuals")
    for a in ax:
        a.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def _in_drop(result) -> int:
    speed = np.abs(result.static.pairs.speed)
    q_dot_s = result.parameters["q_dot_s"]
    return int(np.sum((speed > 0.3 * q_dot_s) & (speed < 2.0 * q_dot_s)))


def report_text(result, figures: dict[str, Path]) -> str:
    st, pre, data = result.static, result.presliding, result.data
    lines = ["# Friction identification", "",
             f"Experiment: {result.record.plan.duration:.1f} s (a velocity sweep of {len(result.points.v)} holds, "
             f"|v| {np.abs(result.points.v).min():.3g} .. {np.abs(result.points.v).max():.3g} rad/s in both directions, then pre-sliding torque tests of "
             f"+-{data.amplitude:.3g} N m). Inertia assumed: J = {result.J:g} kg m^2. Constant torque seen by the "
             f"sweep: T_off = {result.T_offset:.3g} N m. Seed {result.seed}.", "",
             "| parameter | estimate | 95 % interval | unit | start (from the data) |", "|---|---|---|---|---|"]
    guess = {**st.guess, **pre.guess}
    for k, v in result.parameters.items():
        lo, hi = result.intervals[k]
        lines.append(f"| {k} | {v:.5g} | [{lo:.5g}, {hi:.5g}] | {UNITS[k]} | {guess[k]:.4g} |")
    lines += ["", "Intervals: T_c, T_s, q_dot_s, sigma_2 from a seeded parametric bootstrap of the sweep's "
              f"hold means ({st.bootstrap} refits; reduced chi-square {st.chi2_reduced:.3g}); sigma_0, sigma_1 from "
              "the Jacobian block-sandwich covariance, the static parameters' covariance propagated and a seeded "
              "bootstrap over the encoder grid. A 10 % error in J moves sigma_0 by "
              f"{10 * pre.sensitivity_J['sigma_0']:+.2g} % and sigma_1 by {10 * pre.sensitivity_J['sigma_1']:+.2g} %.",
              "", f"Pre-sliding fit: residual {pre.residual_rms / (data.resolution or 1):.2f} counts rms "
              f"(encoder count {data.resolution:.3g} rad; the tests span {np.ptp(data.y) / (data.resolution or 1):.0f} "
              f"counts), bristles loaded to {pre.max_load:.2f} of break-away, constant load "
              f"{pre.load:.3g} N m.", "", "## What limits each estimate", "",
              f"- T_c, T_s: the scatter of the hold means (median standard error {np.median(result.points.se):.2g} "
              "N m: the velocity loop's torque noise on the encoder-based velocity) and the loop's settling.",
              f"- q_dot_s: the holds inside the Stribeck drop ({_in_drop(result)} speeds between 0.3 and 2 q_dot_s) "
              "and their scatter.",
              f"- sigma_2: the top speed: sigma_2 v_max = {result.parameters['sigma_2'] * np.abs(result.points.v).max():.3g}"
              f" N m against T_c = {result.parameters['T_c']:.3g} N m.",
              "- sigma_0 [N m/rad] / sigma_1 [N m s/rad], the standard deviation of each part alone: "
              + "; ".join(f"{part} {v['sigma_0']:.2g} / {v['sigma_1']:.2g}" for part, v in pre.std_parts.items())
              + ". Above the residuals' share it is the encoder's quantization of a response a few counts wide "
              "(the encoder grid), then the inertia assumed (above).", ""]
    if result.warnings:
        lines += ["## Warnings", ""] + [f"- {w}" for w in result.warnings] + [""]
    captions = {"stribeck": "Stribeck curve: measured hold means (95 % error bars) and the fitted static map",
                "presliding": "Pre-sliding response against the fitted model",
                "residuals": "Fit residuals"}
    for name, path in figures.items():
        lines += [f"## {captions[name]}", "", f"![{name}]({path.name})", ""]
    lines += ["Files: parameters.json (the six values, SI units), fit.json (intervals, methods, the points), "
              "controller.ssv (the controller's nominal model), plant.ssv (the plant's friction, scale factors 1 and "
              "no drift), "
              "experiment.csv (the recording)."]
    return "\n".join(lines) + "\n"
