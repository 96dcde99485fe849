"""The sweep's stability map: the measured outcome of every cell over the exact sampled-data region.

Axes: sampling interval h (ms) and loop latency d (ms): the region ρ(h, d) < 1 of the linearised
discrete loop (``controller.theory.sampled.region_map``) of the sweep's law, M̂ and plant (TARC: its
F-TDC loop, ĉ = 0 — the basis of ``harness.theory_sampled.theory_check``), shaded by ρ, its boundary
ρ = 1 in black; Theorem 1's h_max and the continuous-delay margin as the lines h + d = value. Each
cell and seed is a marker at (its h, its measured loop-latency p99): red cross = not bounded (uub
false: growing or diverged), whatever the verdict; purple square = bounded but saturated (a limit
cycle: more than 1 % of the samples at the torque limit); green circle = stable and verdict pass;
orange triangle = stable but the verdict failed (e.g. cross-track or watchdog). The legend is below
the axes (it hides no marker); a line the axes do not reach is listed as such, with its value.
Drawn with matplotlib's Agg canvas (no display).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from controller.theory.sampled import region_map
from harness.report.stability_map import line_label
from harness.scenario import Scenario
from harness.theory_sampled import loop_spec, scenario_with_flags


def region_for(base: Scenario, hs: np.ndarray, ds: np.ndarray) -> tuple[Any, str]:
    """(RegionMap, basis) of the base scenario's law over the grid."""
    kind = base.controller.kind
    sc = scenario_with_flags(base, controller="ftdc") if kind == "tarc" else base
    spec, mode = loop_spec(sc, latency_s=0.0)  # retuned at every h (the window follows h, as in each cell)
    basis = {"tarc": "TARC judged on its F-TDC loop (ĉ = 0)", "asmc": f"ASMC boundary-layer loop at ĉ = {spec.c_hat_used}"}
    return region_map(spec, hs, ds), basis.get(kind, f"{kind.upper()} linear loop") + f" ({mode} mode)"


def draw_sweep_map(spec: Any, rows: Sequence[dict[str, Any]], theory: dict[str, Any], path: str | Path,
                   points: tuple[int, int] = (48, 36)) -> Path:
    """Write the map (``sweep_map_figure``) as a PNG at ``path``; returns the path."""
    fig = sweep_map_figure(spec, rows, theory, points)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    return out


def sweep_map_figure(spec: Any, rows: Sequence[dict[str, Any]], theory: dict[str, Any],
                     points: tuple[int, int] = (48, 36)) -> Any:
    """The map as a matplotlib Figure (Agg canvas); its legend below the axes, where it hides no marker."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import LinearSegmentedColormap
    from matplotlib.figure import Figure

    base: Scenario = spec.base
    h_cells = np.array([r["h_s"] for r in rows], dtype=float)
    d_cells = np.array([np.nan if r["latency_p99_s"] is None else r["latency_p99_s"] for r in rows], dtype=float)
    h_lo = max(1e-4, float(np.min(h_cells)) / 1.4)
    h_hi = float(np.max(h_cells)) * 1.3
    d_top = float(np.nanmax(d_cells)) if np.any(np.isfinite(d_cells)) else 0.02
    d_hi = max(0.01, 1.2 * d_top)
    hs = np.linspace(h_lo, h_hi, points[0])
    ds = np.linspace(0.0, d_hi, points[1])
    region, basis = region_for(base, hs, ds)
    rho = np.where(np.isfinite(region.rho), region.rho, np.nan)

    fig = Figure(figsize=(8.0, 6.6), dpi=120, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    h_ms, d_ms = 1e3 * region.h_s, 1e3 * region.latency_s
    stable = np.where(rho < 1.0, rho, np.nan)
    if np.any(np.isfinite(stable)):
        cmap = LinearSegmentedColormap.from_list("stable", ["#1b7837", "#e5f5e0"])
        mesh = ax.pcolormesh(h_ms, d_ms, stable, shading="auto", cmap=cmap, vmin=float(np.nanmin(stable)), vmax=1.0)
        fig.colorbar(mesh, ax=ax, label="spectral radius ρ of the exact loop (stable: ρ < 1)")
    if np.any(np.isfinite(rho)) and np.nanmin(rho) < 1.0 < np.nanmax(rho):
        ax.contour(h_ms, d_ms, rho, levels=[1.0], colors="k", linewidths=1.3)
    ax.plot([], [], color="k", linewidth=1.3, label="exact sampled-data boundary ρ = 1")
    h_line = np.array([h_ms[0], h_ms[-1]])
    t1, margin = theory.get("theorem1_h_max_s"), theory.get("continuous_delay_margin_s")
    h_span = (float(h_ms[0]), float(h_ms[-1]))
    if t1 is not None:
        ax.plot(h_line, 1e3 * t1 - h_line, color="tab:red", linestyle="--",
                label=line_label("Theorem 1", t1, h_span, float(d_ms[-1])))
    if margin is not None:
        ax.plot(h_line, 1e3 * margin - h_line, color="tab:blue", linestyle=":",
                label=line_label("continuous-delay margin", margin, h_span, float(d_ms[-1])))
    styles = (("pass", dict(marker="o", color="#1a9850", label="run: stable, verdict pass")),
              ("bounded", dict(marker="^", color="#f46d43", label="run: stable, verdict fail")),
              ("limit", dict(marker="s", color="#7b3294", label="run: bounded, saturated (> 1 % at the limit)")),
              ("unbounded", dict(marker="x", color="#d73027", label="run: not bounded (growing / diverged)")))
    for kind, st in styles:
        sel = [i for i, r in enumerate(rows) if np.isfinite(d_cells[i]) and _outcome(r) == kind]
        if sel:
            ax.plot(1e3 * h_cells[sel], 1e3 * d_cells[sel], linestyle="none", markersize=7, markeredgewidth=1.6,
                    fillstyle="none" if kind != "unbounded" else "full", **st)
    ax.set_xlim(h_ms[0], h_ms[-1])
    ax.set_ylim(0.0, d_ms[-1])
    ax.set_xlabel("sampling interval h, ms")
    ax.set_ylabel("loop latency d (measured p99 for the runs), ms")
    spec0 = loop_spec(base, retune=False)[0]
    eig = np.linalg.eigvals(np.linalg.solve(spec0.plant.mass, np.asarray(spec0.law.m_hat_matrix))).real
    axis_txt = "delay" if spec.axis == "delay" else "jitter"
    ax.set_title(f"{base.controller.kind.upper()}, eig(M⁻¹M̂) = {', '.join(f'{v:.3g}' for v in sorted(eig))}; "
                 f"{spec.mode} sweep over h × link {axis_txt} ({spec.direction}), {spec.seeds} seed(s)\n{basis}",
                 fontsize=9)
    fig.legend(*ax.get_legend_handles_labels(), loc="outside lower center", ncols=2, fontsize=7, frameon=False)
    return fig


def _outcome(row: dict[str, Any]) -> str:
    if not row["uub"]:
        return "unbounded"
    if not row["stable"]:
        return "limit"
    return "pass" if row["verdict"] == "pass" else "bounded"
