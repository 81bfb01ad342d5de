"""`boomd report LOG -o DIR`: a run's log as figures and one self-contained HTML page.

PNG figures (matplotlib, the `dev`/`learn` extra; the daemon's runtime does not need it):
joint positions and rates against daemon time with their limits, collar and toe error per hole
(labelled), the cycle-time histogram, the state and fault timeline; `report.html` embeds them
(base64) with the summary table of boomd.replay, so the one file can be mailed.
"""

from __future__ import annotations

import base64
import html
from pathlib import Path

import numpy as np

from boomd import replay
from boomd.errors import BoomdError

STATE_COLORS = {"STARTUP": "0.85", "WAITING": "0.7", "IDLE": "tab:gray", "SEEKING": "tab:blue", "ALIGNED": "tab:green",
                "FAULT": "tab:red", "ESTOP": "darkred", "SHUTDOWN": "black"}


def _plt():
    try:
        import matplotlib
    except ImportError:
        raise BoomdError("boomd report needs matplotlib (pip install -e '.[dev]')") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _shade_holes(ax, seeks):
    for k in seeks:
        ax.axvspan(k["start_t"], k["end_t"], color="tab:blue", alpha=0.06, lw=0)


def joints_figure(path, run, model, key: str, title: str):
    """Per joint, q (or the sent rate) against time with the joint's limits (deg or mm)."""
    plt = _plt()
    cycles = run.cycles
    t = np.array([c["t"] for c in cycles])
    v = np.array([replay._floats(c[key]) for c in cycles])
    scale = np.where(model.prismatic, 1.0, np.degrees(1.0))
    unit = [("mm" if p else "deg") + ("/s" if key != "q" else "") for p in model.prismatic]
    lo, hi = (model.q_min, model.q_max) if key == "q" else (-model.a_max, model.a_max)
    fig, axes = plt.subplots(4, 2, figsize=(13, 10), sharex=True, constrained_layout=True)
    seeks = replay.seeks(cycles)
    for j, ax in enumerate(axes.T.flat):
        _shade_holes(ax, seeks)
        ax.plot(t, v[:, j] * scale[j], lw=1, color="tab:blue")
        for bound in (lo[j], hi[j]):
            ax.axhline(bound * scale[j], color="tab:red", ls="--", lw=0.8)
        ax.set_title(f"{j + 1} {model.joint_names[j]}", fontsize=9)
        ax.set_ylabel(unit[j])
    for ax in axes[-1]:
        ax.set_xlabel("daemon time, s")
    axes[0, 0].plot([], [], color="tab:red", ls="--", label="limit")
    axes[0, 0].legend(fontsize=8, loc="upper right")
    fig.suptitle(title + " (shaded: seeking a hole)")
    fig.savefig(path, dpi=90)
    plt.close(fig)


def errors_figure(path, run):
    """Collar and toe error (the daemon's, from its feedback) while seeking, each hole labelled."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(13, 4.5), constrained_layout=True)
    seeks = replay.seeks(run.cycles)
    for c_key, color, label in (("delta_current_mm", "tab:blue", "collar"), ("delta_preview_mm", "tab:orange", "toe")):
        t = [c["t"] for c in run.cycles if c["state"] in replay.ENABLED and c[c_key]]
        e = [np.linalg.norm(c[c_key]) for c in run.cycles if c["state"] in replay.ENABLED and c[c_key]]
        ax.semilogy(t, np.maximum(e, 1e-2), ".", ms=2, color=color, label=label)
    for k in seeks:
        ax.axvline(k["start_t"], color="0.8", lw=0.6)
        ax.text(k["start_t"], 1.02, str(k["hole_id"]), transform=ax.get_xaxis_transform(), fontsize=7, rotation=90,
                va="bottom")
    tol = None
    try:
        tol = replay.logged_config(run).alignment["precision_collar_mm"]
    except BoomdError:
        pass
    if tol:
        ax.axhline(tol, color="0.3", ls="--", lw=0.8, label=f"collar precision {tol:g} mm")
    ax.set_xlabel("daemon time, s")
    ax.set_ylabel("error, mm (log)")
    ax.legend(fontsize=8, loc="upper right")
    fig.savefig(path, dpi=90)
    plt.close(fig)


def cycle_time_figure(path, run):
    plt = _plt()
    compute = [c["compute_ms"] for c in run.cycles[1:] if c.get("compute_ms") is not None]
    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    ax.hist(compute, bins=60, color="tab:blue")
    if compute:
        p99 = float(np.percentile(compute, 99))
        ax.axvline(p99, color="tab:red", ls="--", lw=0.8, label=f"p99 {p99:.2f} ms")
        ax.legend(fontsize=8)
    ax.set_xlabel("cycle compute time, ms (wall)")
    ax.set_ylabel("cycles")
    fig.savefig(path, dpi=90)
    plt.close(fig)


def timeline_figure(path, run, summary):
    """The daemon's states as bands against time, faults as red marks."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(13, 2.4), constrained_layout=True)
    changes = summary["state_changes"]
    end = run.cycles[-1]["t"] if run.cycles else 0.0
    seen = set()
    for a, b in zip(changes, changes[1:] + [{"t": end + 0.1}]):
        state = a["to"]
        ax.broken_barh([(a["t"], b["t"] - a["t"])], (0, 1), color=STATE_COLORS.get(state, "0.5"),
                       label=None if state in seen else state)
        seen.add(state)
    for f in summary["faults"]:
        ax.plot([f["t"]], [1.2], "v", color="tab:red")
    if summary["faults"]:
        ax.plot([], [], "v", color="tab:red", label="fault")
    ax.set_yticks([])
    ax.set_ylim(0, 1.4)
    ax.set_xlabel("daemon time, s")
    ax.legend(ncol=8, fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.35))
    fig.savefig(path, dpi=90)
    plt.close(fig)


FIGURES = (("positions.png", "Joint positions and their limits"), ("rates.png", "Sent rates and ±a_max"),
           ("errors.png", "Collar and toe error per hole"), ("cycle_time.png", "Cycle compute time"),
           ("timeline.png", "States and faults"))


def write_report(targets, out_dir) -> list[Path]:
    """The figures and report.html in out_dir; returns the paths written."""
    run = replay.load_run(targets)
    if not run.cycles:
        raise BoomdError(f"{run.files[0].path}: no cycle record in the log: nothing to plot")
    summary = replay.summarize(run)
    model = replay.logged_model(run)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    joints_figure(out / "positions.png", run, model, "q", "Joint positions")
    joints_figure(out / "rates.png", run, model, "limited_output", "Sent rates")
    errors_figure(out / "errors.png", run)
    cycle_time_figure(out / "cycle_time.png", run)
    timeline_figure(out / "timeline.png", run, summary)
    page = out / "report.html"
    page.write_text(render_html(summary, out))
    return [out / name for name, _ in FIGURES] + [page]


def render_html(summary: dict, out: Path) -> str:
    esc = html.escape
    rows = "".join(
        f"<tr><td>{esc(str(k['hole_id']))}</td><td>{k['start_t']:.1f}</td><td>{k['end_t']:.1f}</td><td>{k['steps']}</td>"
        f"<td>{replay._fmt(k['steps_to_aligned'], 'd')}</td><td>{replay._fmt(k.get('collar_mm'), '.2f')}</td>"
        f"<td>{replay._fmt(k.get('toe_mm'), '.2f')}</td><td>{esc(k['ended_by'])}</td></tr>" for k in summary["seeks"])
    true_rows = "".join(
        f"<tr><td>{esc(h['id'])}</td><td>{h['current_mm']:.3f}</td><td>{h['preview_mm']:.3f}</td>"
        f"<td>{replay._fmt(h['daemon_steps'], 'd')}</td></tr>" for h in summary.get("true", {}).get("holes", []))
    images = "".join(
        f"<h2>{esc(title)}</h2><img alt='{esc(title)}' src='data:image/png;base64,"
        f"{base64.b64encode((out / name).read_bytes()).decode()}'>" for name, title in FIGURES)
    lost = "".join(f"<p class='lost'>LOST: {esc(x)}</p>" for x in summary["lost"])
    return f"""<!doctype html>
<html><head><meta charset="utf-8"><title>boomd run report</title>
<style>body{{font-family:sans-serif;margin:2em;max-width:1300px}} table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:2px 8px;text-align:right}} img{{max-width:100%}} .lost{{color:#b00}}</style>
</head><body><h1>boomd run report</h1>
<pre>{esc(replay.format_summary(summary).split(chr(10) + chr(10))[0])}</pre>{lost}
<h2>Holes sought (the daemon's view)</h2>
<table><tr><th>hole</th><th>from s</th><th>to s</th><th>steps</th><th>aligned at step</th><th>collar mm</th>
<th>toe mm</th><th>ended by</th></tr>{rows}</table>
{"<h2>True errors (simulated boom)</h2><table><tr><th>hole</th><th>collar mm</th><th>toe mm</th><th>steps</th></tr>" + true_rows + "</table>" if true_rows else ""}
{images}
</body></html>
"""
