"""The sampled-data stability map: the stable region over (h, latency) with the paper's bounds as lines.

Drawn with matplotlib's Agg canvas (no display, no global backend switch). The region is
ρ(h, d) < 1 of the exact loop map (``controller.theory.sampled.region_map``), shaded by ρ; the
boundary ρ = 1 is a contour line. Theorem 1's h_max and the continuous-delay margin are drawn as
the lines h + d = value: the paper's bound is read as "max interval + max latency <= h_max" (the
run verdict's ``within_paper_bound``), the continuous delay equation's margin likewise (a
reference only: it is not the sampled loop).
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from controller.errors import ConfigError
from controller.theory.sampled import RegionMap


def line_label(name: str, value_s: float, h_range_ms: tuple[float, float], d_top_ms: float) -> str:
    """The legend text of the line h + d = value: with where it lies when the axes do not show it
    (the axes span h_range_ms × [0, d_top_ms]: the line crosses them when h_lo <= value <= h_hi + d_top)."""
    value_ms = 1e3 * value_s
    text = f"{name}: h + d = {value_ms:.1f} ms"
    h_lo, h_hi = h_range_ms
    if value_ms > h_hi + d_top_ms:
        return text + f" (beyond the axes, which reach h + d = {h_hi + d_top_ms:.1f} ms)"
    if value_ms < h_lo:
        return text + f" (below the axes, which start at h = {h_lo:.1f} ms)"
    return text


def draw_stability_map(region: RegionMap, path: str | Path, *, title: str = "",
                       theorem1_h_max_s: float | None = None, delay_margin_s: float | None = None,
                       point: tuple[float, float] | None = None,
                       extra_lines: Sequence[tuple[str, float]] = ()) -> Path:
    """Write the map as a PNG at ``path``; returns the path.

    point: (h_s, latency_s) marked with a cross (e.g. the configured or measured timing);
    extra_lines: further (label, value_s) drawn as h + d = value.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import LinearSegmentedColormap
    from matplotlib.figure import Figure

    out = Path(path)
    if out.suffix.lower() != ".png":
        raise ConfigError("map", str(path), "the stability map is written as a .png file")
    h_ms = 1e3 * region.h_s
    d_ms = 1e3 * region.latency_s
    rho = np.where(np.isfinite(region.rho), region.rho, np.nan)
    fig = Figure(figsize=(7.5, 5.8), dpi=120, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    stable = np.where(rho < 1.0, rho, np.nan)
    cmap = LinearSegmentedColormap.from_list("stable", ["#1b7837", "#d9f0d3"])
    mesh = ax.pcolormesh(h_ms, d_ms, stable, shading="auto", cmap=cmap, vmin=float(np.nanmin(stable)) if
                         np.any(np.isfinite(stable)) else 0.0, vmax=1.0)
    fig.colorbar(mesh, ax=ax, label="spectral radius ρ (stable: ρ < 1)")
    if np.any(np.isfinite(rho)) and np.nanmin(rho) < 1.0 < np.nanmax(rho):
        ax.contour(h_ms, d_ms, rho, levels=[1.0], colors="k", linewidths=1.2)
    h_line = np.array([h_ms[0], h_ms[-1]])
    span = (float(h_ms[0]), float(h_ms[-1]))
    lines = []
    if theorem1_h_max_s is not None:
        lines.append((line_label("Theorem 1", theorem1_h_max_s, span, float(d_ms[-1])), theorem1_h_max_s, "tab:red", "--"))
    if delay_margin_s is not None:
        lines.append((line_label("continuous-delay margin", delay_margin_s, span, float(d_ms[-1])), delay_margin_s,
                      "tab:blue", ":"))
    for label, value in extra_lines:
        lines.append((label, value, "tab:purple", "-."))
    for label, value, colour, style in lines:
        ax.plot(h_line, 1e3 * value - h_line, color=colour, linestyle=style, label=label)
    if point is not None:
        ax.plot([1e3 * point[0]], [1e3 * point[1]], marker="x", color="k", markersize=9, linestyle="none",
                label=f"h = {1e3 * point[0]:.1f} ms, d = {1e3 * point[1]:.1f} ms")
    ax.set_xlim(h_ms[0], h_ms[-1])
    ax.set_ylim(d_ms[0], d_ms[-1])
    ax.set_xlabel("sampling interval h, ms")
    ax.set_ylabel("input latency d, ms")
    ax.set_title(title or "exact sampled-data stability region (black: ρ = 1)")
    if lines or point is not None:  # below the axes: it hides none of the region
        fig.legend(loc="outside lower center", ncol=2, fontsize=8, frameon=False)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    return out
