"""The comparison's table, and report.md with figures like the paper's Figs. 5-15."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .convergence import convergence_section
from .experiment import SCENARIO_TEXT

__all__ = ["format_table", "write_report", "write_summary"]


_RATIOS = ("AB", "ABFO", "ABFORO", "oracle")  # the ratio columns, where the mode ran


def format_table(results: dict) -> str:
    """The metrics per scenario and mode, the ratios to AB, ABFO, ABFORO and the oracle (of
    those that ran), and the claims (for every reference when ``results`` holds several)."""
    if "references" in results:
        return "\n\n".join(format_table(r) for r in results["references"].values())
    lines = [f"reference {results['reference']}, metrics over t in "
             f"[{results['window'][0]:g}, {results['window'][1]:g}] s (errors in rad, torque in N m)", ""]
    ran = next(iter(results["scenarios"].values()), {})
    ratios = [m for m in _RATIOS if m in ran]
    lines.append(f"{'scenario':8s} {'mode':9s} {'rms_error':>11s} {'max_error':>11s} {'rms_u':>8s}"
                 + "".join(f" {'/' + m:>7s}" for m in ratios))
    for s, rows in results["scenarios"].items():
        for m, v in rows.items():
            lines.append(f"{s:8s} {m:9s} {v['rms_error']:11.3e} {v['max_error']:11.3e} {v['rms_u']:8.4f}"
                         + "".join(f" {v['rms_error'] / rows[r]['rms_error']:7.3f}" for r in ratios))
    lines.append("")
    for c in results["checks"]:
        lines.append(f"  [{'pass' if c['passed'] else 'FAIL'}] {c['scenario']}: {c['claim']}  (ratio {c['ratio']:.3f})")
    return "\n".join(lines)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _present(data, modes):
    return [m for m in modes if m in data]


def _first(data, modes):
    return next(iter(_present(data, modes)), None)


def _tracking(plt, data):
    modes = _present(data, ("AB", "ABFO", "ABFORO", "composite"))
    if not modes:
        return None
    fig, ax = plt.subplots(len(modes), 1, sharex=True, figsize=(8, 1.5 + 1.9 * len(modes)), squeeze=False)
    for a, m in zip(ax[:, 0], modes):
        d = data[m]
        a.plot(d["time"], d["trajectory.q_d"], "k--", lw=1, label="command q_d")
        a.plot(d["time"], d["plant.q_true"], lw=1, label=f"output q ({m})")
        a.set_ylabel("rad")
        a.legend(loc="upper right", fontsize=8)
    ax[-1, 0].set_xlabel("time [s]")
    return fig, "tracking", "Command position input and output (paper Figs. 5, 6, 8)"


def _control(plt, data):
    modes = _present(data, ("ABFO", "ABFORO", "composite"))
    if not modes:
        return None
    fig, ax = plt.subplots(len(modes), 1, sharex=True, figsize=(8, 1 + 2 * len(modes)), squeeze=False)
    for a, m in zip(ax[:, 0], modes):
        a.plot(data[m]["time"], data[m]["controller.u"], lw=0.8)
        a.set_ylabel(f"u {m} [N m]")
    ax[-1, 0].set_xlabel("time [s]")
    return fig, "control", f"Control input of {', '.join(modes)} (paper Figs. 7, 9)"


def _errors(plt, data):
    fig, ax = plt.subplots(1, 1, figsize=(8, 4))
    for m, d in data.items():
        ax.plot(d["time"], (d["plant.q_true"] - d["trajectory.q_d"]) * 1e3, lw=0.8, label=m)
    ax.set_ylabel("tracking error [mrad]")
    ax.set_xlabel("time [s]")
    ax.legend(fontsize=8)
    return fig, "errors", "Tracking errors of all modes (paper Fig. 10)"


def _friction_states(plt, data):
    m = _first(data, ("ABFORO", "composite", "ABFO", "oracle"))
    if m is None:
        return None
    d = data[m]
    fig, ax = plt.subplots(2, 1, sharex=True, figsize=(8, 5))
    for a, k in zip(ax, ("z0_hat", "z1_hat")):
        a.plot(d["time"], d["plant.z"] * 1e3, "k", lw=0.8, label="true z")
        a.plot(d["time"], d[f"controller.{k}"] * 1e3, lw=0.8, label=k)
        a.set_ylabel("mrad")
        a.legend(fontsize=8)
    ax[-1].set_xlabel("time [s]")
    return fig, "friction_states", f"Estimated friction states z0_hat, z1_hat, {m} (paper Figs. 11, 12)"


def _parameters(plt, data):
    modes = _present(data, ("ABFO", "ABFORO", "composite"))
    if not modes:
        return None
    fig, ax = plt.subplots(3, 1, sharex=True, figsize=(8, 7))
    for a, k in zip(ax, ("alpha0_hat", "alpha3_hat", "alpha4_hat")):
        for m in modes:
            a.plot(data[m]["time"], data[m][f"controller.{k}"], lw=0.8, label=m)
        a.set_ylabel(k)
        a.legend(fontsize=8)
    ax[-1].set_xlabel("time [s]")
    return fig, "parameters", "Estimated friction parameters (paper Figs. 13-15)"


def _disturbance(plt, data):
    m = _first(data, ("ABFORO", "composite"))
    if m is None:
        return None
    d = data[m]
    fig, ax = plt.subplots(1, 1, figsize=(8, 4))
    ax.plot(d["time"], d["plant.T_d"], "k", lw=0.8, label="true T_d")
    ax.plot(d["time"], d["plant.T_f"] - d["controller.T_f_hat"] + d["plant.T_d"], color="0.6", lw=0.6,
            label="true lumped T_f - T_f_hat + T_d")
    ax.plot(d["time"], d["estimator.T_d_dob"], lw=0.8, label="T_d_dob")
    ax.plot(d["time"], d["estimator.T_d_target"], lw=0.8, label="T_d_target (T_d_dob minus its fit on T_f_hat's terms)")
    ax.plot(d["time"], d["estimator.T_d_hat"], lw=0.8, label="T_d_hat (RNN)")
    ax.plot(d["time"], d["controller.E_hat"], lw=0.8, label="E_hat")
    ax.set_ylabel("N m")
    ax.set_xlabel("time [s]")
    ax.legend(fontsize=8)
    return fig, "disturbance", f"RNN estimate T_d_hat and E_hat against the true disturbance ({m})"


FIGURES = (_tracking, _control, _errors, _friction_states, _parameters, _disturbance)


def _save(plt, made, path: Path) -> tuple[str, str]:
    fig, _, caption = made
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path.name, caption


def write_report(out: Path, results: dict, series: dict, probe: dict | None = None) -> Path:
    """out/report.md and one PNG per figure and scenario; ``series[scenario, mode]`` are
    the recorded signals (reduced) of each run, ``probe[mode]`` those of the composite
    mode's excitation probe (:data:`.experiment.PROBE`), if it ran."""
    plt = _plt()
    figs: dict[str, list[tuple[str, str]]] = {}
    data = {s: {m: {k: np.asarray(v) for k, v in series[s, m].items()} for m in rows}
            for s, rows in results["scenarios"].items()}
    for s in results["scenarios"]:
        figs[s] = []
        for figure in FIGURES:
            made = figure(plt, data[s])
            if made is not None:
                figs[s].append(_save(plt, made, out / f"{s}_{made[1]}.png"))
    lines = ["# The paper's comparison, reproduced", "",
             f"System `{results['system']}` ({results['backend']} backend), reference {results['reference']}, "
             f"{results['stop_time']:g} s at {results['step'] * 1e3:g} ms, metrics over t in "
             f"[{results['window'][0]:g}, {results['window'][1]:g}] s. "
             "rms_error and max_error are the true position error q - q_d in rad; rms_u the command in N m.", "",
             "```", format_table(results), "```", ""]
    lines += convergence_section(plt, out, results, data, probe)
    for s, items in figs.items():
        lines += [f"## {s}: {SCENARIO_TEXT.get(s, '')}", ""]
        for name, caption in items:
            lines += [f"![{caption}]({name})", "", f"*{caption}*", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path


def write_summary(out: Path, results: dict) -> Path:
    """out/report.md for several references: each one's table and checks, the claims that
    fail listed first, and a link to the reference's own report with its figures."""
    failed = [(r, c) for r, res in results["references"].items() for c in res["checks"] if not c["passed"]]
    lines = ["# The paper's comparison, reproduced on every reference", "",
             f"System `{results['system']}` ({results['backend']} backend), {results['stop_time']:g} s at "
             f"{results['step'] * 1e3:g} ms, metrics over t in [{results['window'][0]:g}, "
             f"{results['window'][1]:g}] s (errors in rad, torque in N m).", ""]
    lines += ["Claims that do not hold:" if failed else "Every claim holds.", ""]
    lines += [f"- {r} {c['scenario']}: {c['claim']} (ratio {c['ratio']:.3f})" for r, c in failed]
    for r, res in results["references"].items():
        lines += ["", f"## {r}", "", f"Figures: [{r}/report.md]({r}/report.md)", "", "```", format_table(res), "```"]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
