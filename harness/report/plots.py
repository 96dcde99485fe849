"""PNG plots of a run report (matplotlib, Agg backend: no display needed).

``write_plots(series, out_dir)`` writes one PNG per plot and returns {name: path} in report order:

- ``path``: x–y path of the robot (ground truth) against the desired path (WMR only);
- ``wheel_error``: wheel-angle error e = q − q^d per axis over run time;
- ``torque``: commanded torque (TorqueCommand) and applied torque (PlantTruth) per axis;
- ``c_hat``: the adaptive gain ĉ (TARC, ASMC; a note for laws without one);
- ``sampling_interval``: histogram (ms) with the configured h, Theorem 1's h_max and the sampled-data
  region's boundaries along h (at the measured p99 latency) marked;
- ``loop_latency``: histogram with the sampled region's largest stable latency (at the p99 interval):
  the loop's input latency is the latency of the sampled model;
- ``effective_delay``: histogram with the verdict's limit and Theorem 1's h_max (the paper's h is
  the age of the data behind the torque; the effective delay adds the hold to the latency, so the
  sampled latency bound is not drawn there).

Each plot says in its title what is missing instead of being left out, so a report of a run
without (say) telemetry still has every figure.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from controller.errors import TarcHilError
from harness.report.series import ReportSeries

try:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
except ImportError as exc:  # pragma: no cover - a broken install
    raise TarcHilError(f"the report's plots need matplotlib ({exc})") from None

PLOTS = ("path", "wheel_error", "torque", "c_hat", "sampling_interval", "loop_latency", "effective_delay")
DPI = 100
SIZE_IN = (8.0, 4.5)
AXIS_NAMES = {2: ("right", "left")}


def _axis_labels(n: int) -> tuple[str, ...]:
    return AXIS_NAMES.get(n, tuple(f"axis {i + 1}" for i in range(n)))


def _empty(ax: object, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes)  # type: ignore[attr-defined]


def _path(ax: object, s: ReportSeries) -> None:
    ax.set_title("x–y path: ground truth vs desired")  # type: ignore[attr-defined]
    if s.pose is None or len(s.pose) == 0:
        _empty(ax, "no pose in this run (the plant is not a WMR, or no ground truth was recorded)")
        return
    if s.desired_pose is not None:
        ax.plot(s.desired_pose[:, 0], s.desired_pose[:, 1], "--", color="0.4", label="desired")  # type: ignore[attr-defined]
    ax.plot(s.pose[:, 0], s.pose[:, 1], color="C0", label="robot (ground truth)")  # type: ignore[attr-defined]
    ax.plot(s.pose[:1, 0], s.pose[:1, 1], "o", color="C0")  # type: ignore[attr-defined]
    ax.set_xlabel("x (m)")  # type: ignore[attr-defined]
    ax.set_ylabel("y (m)")  # type: ignore[attr-defined]
    ax.set_aspect("equal", adjustable="datalim")  # type: ignore[attr-defined]
    ax.legend()  # type: ignore[attr-defined]


def _error(ax: object, s: ReportSeries) -> None:
    ax.set_title("wheel-angle error e = q − q^d")  # type: ignore[attr-defined]
    if len(s.t_truth_s) == 0:
        _empty(ax, "no ground truth in the run window")
        return
    for i, name in enumerate(_axis_labels(s.axes)):
        ax.plot(s.t_truth_s, s.error_rad[:, i], label=name)  # type: ignore[attr-defined]
    ax.set_xlabel("run time t (s)")  # type: ignore[attr-defined]
    ax.set_ylabel("e (rad)")  # type: ignore[attr-defined]
    ax.legend()  # type: ignore[attr-defined]


def _torque(ax: object, s: ReportSeries) -> None:
    ax.set_title("torque: commanded (controller) and applied (plant)")  # type: ignore[attr-defined]
    if len(s.t_cmd_s) == 0 and len(s.t_truth_s) == 0:
        _empty(ax, "no torque commands or ground truth in the run window")
        return
    for i, name in enumerate(_axis_labels(s.axes)):
        if len(s.t_cmd_s):
            ax.plot(s.t_cmd_s, s.tau_cmd_nm[:, i], color=f"C{i}", lw=1.0, label=f"commanded {name}")  # type: ignore[attr-defined]
        if len(s.t_truth_s):
            ax.step(s.t_truth_s, s.tau_applied_nm[:, i], where="post", color=f"C{i}", lw=0.8, ls="--",  # type: ignore[attr-defined]
                    label=f"applied {name}")
    ax.set_xlabel("run time t (s)")  # type: ignore[attr-defined]
    ax.set_ylabel("τ (N·m)")  # type: ignore[attr-defined]
    ax.legend(fontsize="small")  # type: ignore[attr-defined]


def _c_hat(ax: object, s: ReportSeries) -> None:
    ax.set_title("adaptive gain ĉ")  # type: ignore[attr-defined]
    ok = np.isfinite(s.c_hat)
    if not ok.any():
        _empty(ax, "no ĉ: the law has no adaptive gain (TDC, F-TDC) or no telemetry was recorded")
        return
    ax.plot(s.t_tel_s[ok], s.c_hat[ok], color="C3")  # type: ignore[attr-defined]
    ax.set_xlabel("run time t (s)")  # type: ignore[attr-defined]
    ax.set_ylabel("ĉ")  # type: ignore[attr-defined]


def _hist(ax: object, title: str, values_s: np.ndarray, marks: list[tuple[str, float | None, str]]) -> None:
    ax.set_title(title)  # type: ignore[attr-defined]
    if values_s.size == 0:
        _empty(ax, "no samples in the run window")
        return
    ms = values_s * 1e3
    ax.hist(ms, bins=min(80, max(10, int(np.sqrt(ms.size)))), color="C0", alpha=0.8)  # type: ignore[attr-defined]
    for label, value, style in marks:
        if value is not None and np.isfinite(value):
            ax.axvline(value * 1e3, ls=style, color="k" if style == "-" else "C3", lw=1.2,  # type: ignore[attr-defined]
                       label=f"{label} = {value * 1e3:.4g} ms")
    ax.set_xlabel("ms")  # type: ignore[attr-defined]
    ax.set_ylabel("count")  # type: ignore[attr-defined]
    p50, p99 = np.percentile(ms, [50, 99])
    ax.text(0.99, 0.97, f"n = {ms.size}\np50 = {p50:.4g} ms\np99 = {p99:.4g} ms\nmax = {ms.max():.4g} ms",  # type: ignore[attr-defined]
            ha="right", va="top", transform=ax.transAxes, fontsize="small",  # type: ignore[attr-defined]
            bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "0.8"})
    if any(v is not None and np.isfinite(v) for _, v, _ in marks):
        ax.legend(loc="upper center", fontsize="small")  # type: ignore[attr-defined]


def write_plots(s: ReportSeries, out_dir: Path) -> dict[str, Path]:
    """Write the PNGs of ``PLOTS`` into ``out_dir``; {name: path} in report order."""
    b = s.bounds
    draw = {
        "path": lambda ax: _path(ax, s),
        "wheel_error": lambda ax: _error(ax, s),
        "torque": lambda ax: _torque(ax, s),
        "c_hat": lambda ax: _c_hat(ax, s),
        "sampling_interval": lambda ax: _hist(ax, "sampling interval (controller sample times)", s.sampling_interval_s, [
            ("configured h", b.h_s, "-"), ("Theorem 1 h_max", b.theorem1_h_max_s, ":"),
            ("sampled region: low h", b.sampled_h_low_s, "--"), ("sampled region: high h", b.sampled_h_high_s, "--")]),
        "loop_latency": lambda ax: _hist(ax, "loop latency (sensor sample → torque applied)", s.loop_latency_s, [
            ("sampled region: max latency at p99 interval", b.sampled_latency_max_s, "--")]),
        "effective_delay": lambda ax: _hist(ax, "effective delay at each truth sample (age of the data behind the torque)",
                                            s.effective_delay_s, [
            ("verdict.max_effective_delay_s", b.max_effective_delay_s, "-"),
            ("Theorem 1 h_max", b.theorem1_h_max_s, ":")]),
    }
    out: dict[str, Path] = {}
    for name in PLOTS:
        fig, ax = plt.subplots(figsize=SIZE_IN, dpi=DPI)
        try:
            draw[name](ax)
            fig.tight_layout()
            path = out_dir / f"{name}.png"
            try:
                fig.savefig(path, format="png")
            except OSError as exc:
                raise TarcHilError(f"{path}: cannot write the plot: {exc.strerror or exc}") from None
            out[name] = path
        finally:
            plt.close(fig)
    return out
