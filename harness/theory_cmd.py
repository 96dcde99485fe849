"""Glue for ``tarc-hil theory``: Theorem 1/2 bounds, exact delay margin, optional empirical margin.

No I/O beyond ``load_gain_file``; nothing heavy is imported (the empirical margin is injected as
``empirical_fn(k1, k2, law) -> float``, e.g. ``harness.sim.empirical_margin``). Everything returned
is JSON-serialisable (floats, lists, None).
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from controller.errors import ConfigError
from controller.matrices import FloatArray, as_matrix
from controller.theory import exact_delay_margin, theorem1_h_max, theorem2_h_max, validate_gains

EmpiricalFn = Callable[[FloatArray, FloatArray, str], float]
"""(K1, K2, law) -> largest sampling interval h (s) at which the simulated loop stays stable."""

DEFAULT_LAWS: tuple[str, ...] = ("tdc", "ftdc", "tarc")


def _gain(spec: Any, n: int, name: str) -> FloatArray:
    return as_matrix(spec if not isinstance(spec, np.ndarray) else spec.tolist(), n, name)


def load_gain_file(path: str | Path, n: int | None = None) -> tuple[FloatArray, FloatArray]:
    """(K1, K2) from a JSON or TOML file with keys ``k1``, ``k2`` (top level or in a ``gains`` table).

    Values: scalar (times identity of dimension n, default 2), diagonal list, or n x n nested list;
    n is taken from the matrix when one is given.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError("gain_file", str(p), f"cannot read: {exc}") from exc
    try:
        data = tomllib.loads(text) if p.suffix.lower() == ".toml" else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError("gain_file", str(p), f"not valid {'TOML' if p.suffix.lower() == '.toml' else 'JSON'}: {exc}") from exc
    if isinstance(data, dict) and isinstance(data.get("gains"), dict):
        data = data["gains"]
    if not isinstance(data, dict) or "k1" not in data or "k2" not in data:
        raise ConfigError("gain_file", str(p), "must define k1 and k2 (top level or in a [gains] table)")
    if n is None:
        dims = [len(v) for v in (data["k1"], data["k2"]) if isinstance(v, list)]
        n = dims[0] if dims else 2
    k1, k2 = _gain(data["k1"], n, "k1"), _gain(data["k2"], n, "k2")
    return validate_gains(k1, k2)


def _as_gains(k1: Any, k2: Any, n: int) -> tuple[FloatArray, FloatArray]:
    return validate_gains(_gain(k1, n, "k1"), _gain(k2, n, "k2"))


def _mat(m: FloatArray) -> list[list[float]]:
    return [[float(v) for v in row] for row in np.asarray(m)]


def _f(v: float | None) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


def empirical_margin_bisect(stable: Callable[[float], bool], h_lo: float, h_hi: float, tol: float) -> float:
    """Largest h (s) with stable(h) True, by bisection on [h_lo, h_hi] to an absolute tolerance tol.

    Assumes stability is lost once, going up in h. Returns h_lo-side bracket (a stable value).
    Edge cases: stable(h_lo) False -> 0.0 (breaks down already at h_lo); stable(h_hi) True ->
    h_hi (the breakdown lies beyond the bracket; the result is a lower bound).
    """
    if not (0.0 < h_lo < h_hi and math.isfinite(h_hi)):
        raise ConfigError("h_lo,h_hi", (h_lo, h_hi), "need 0 < h_lo < h_hi < inf")
    if not tol > 0.0:
        raise ConfigError("tol", tol, "bisection tolerance must be > 0 s")
    if not stable(h_lo):
        return 0.0
    if stable(h_hi):
        return float(h_hi)
    lo, hi = h_lo, h_hi
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if stable(mid):
            lo = mid
        else:
            hi = mid
    return float(lo)


def theory_report(
    k1: Any,
    k2: Any,
    n: int = 2,
    lam: int = 2,
    varsigma: float = 0.03,
    empirical: bool = False,
    empirical_fn: EmpiricalFn | None = None,
    *,
    laws: Sequence[str] = DEFAULT_LAWS,
    starts: int = 6,
) -> dict[str, Any]:
    """Theorem 1 and 2 bounds, exact margin and (optionally) empirical margins for K1, K2.

    k1, k2: scalar (times I_n), diagonal list or n x n matrix. With empirical=True, empirical_fn
    is called once per law and ``empirical_margin_s`` is {law: h}; otherwise it is None.
    ``theorem2`` additionally carries ``reason`` (None when a certificate exists).
    """
    k1a, k2a = _as_gains(k1, k2, n)
    t1 = theorem1_h_max(k1a, k2a, starts=starts)
    t2 = theorem2_h_max(k1a, k2a, lam, varsigma, starts=max(1, min(starts, 4)))
    try:
        exact: float | None = exact_delay_margin(k1a, k2a)
    except ConfigError:
        exact = None
    emp: dict[str, float | None] | None = None
    if empirical:
        if empirical_fn is None:
            raise ConfigError("empirical_fn", None, "empirical=True needs an empirical_fn(k1, k2, law) -> h")
        emp = {law: _f(float(empirical_fn(k1a, k2a, law))) for law in laws}
    c1 = t1.certificate
    c2 = t2.certificate
    return {
        "gains": {"k1": _mat(k1a), "k2": _mat(k2a)},
        "theorem1": {
            "h_max_s": float(t1.h_max_s),
            "lambda_min": float(t1.lambda_min),
            "certificate": {"Q": _mat(c1.Q), "D": _mat(c1.D), "beta": float(c1.beta), "xi": float(c1.xi),
                            "P": _mat(c1.P)},
            "search": {"starts": int(t1.starts), "agreeing_starts": int(t1.agreeing_starts)},
        },
        "theorem2": {
            "h_max_s": float(t2.h_max_s),
            "lambda_min": _f(t2.lambda_min),
            "certificate": None
            if c2 is None
            else {"Q": _mat(c2.Q), "D": _mat(c2.D), "L": _mat(c2.L), "beta": float(c2.beta), "xi": float(c2.xi),
                  "P": _mat(c2.P)},
            "reason": t2.reason,
        },
        "exact_delay_margin_s": _f(exact),
        "empirical_margin_s": emp,
    }


def _g(v: Any) -> str:
    return "—" if v is None else f"{float(v):.4g}"


def format_theory_report(report: dict[str, Any]) -> str:
    """A readable table plus the plain sentence on the admissible sampling interval."""
    t1, t2 = report["theorem1"], report["theorem2"]
    rows = [
        ("Theorem 1 (TDC), h_max", f"{_g(t1['h_max_s'])} s", f"λ_min(Ψ) = {t1['lambda_min']:.3g}, β = {t1['certificate']['beta']:.4g}, ξ = {t1['certificate']['xi']:.7g}"
         + (f"; {t1['search']['agreeing_starts']}/{t1['search']['starts']} search starts agree within 1 %" if "search" in t1 else "")),
        (
            "Theorem 2 (F-TDC/TARC), h_max",
            f"{_g(t2['h_max_s'])} s",
            "infeasible" if t2["certificate"] is None else f"λ_min(Θ) = {t2['lambda_min']:.3g}",
        ),
        ("exact delay margin", f"{_g(report['exact_delay_margin_s'])} s", "ë = −K2 ė(t−h) − K1 e(t−h)"),
    ]
    emp = report.get("empirical_margin_s")
    if emp:
        rows += [(f"empirical breakdown ({law})", f"{_g(h)} s", "emulator") for law, h in emp.items()]
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len(r[1]) for r in rows)
    lines = [f"K1 = {report['gains']['k1']}", f"K2 = {report['gains']['k2']}", ""]
    lines += [f"{a:<{w0}}  {b:>{w1}}  {c}" for a, b, c in rows]
    t2_text = f"{_g(t2['h_max_s'])} s (Theorem 2)"
    if t2["certificate"] is None:
        t2_text = "0 s (Theorem 2: no h > 0 is admissible)"
    lines += ["", f"with these gains the sampling interval must not exceed {_g(t1['h_max_s'])} s (Theorem 1) / {t2_text}"]
    if t2.get("reason"):
        lines.append(f"Theorem 2: {t2['reason']}")
    return "\n".join(lines)


def _ratio(a: float | None, b: float | None) -> float | None:
    if a is None or b is None or not b > 0.0:
        return None
    return float(a / b)


def theory_sweep(
    omegas: Iterable[float],
    zeta: float,
    lam: int = 2,
    varsigma: float = 0.03,
    empirical_fn: EmpiricalFn | None = None,
    *,
    n: int = 2,
    laws: Sequence[str] = DEFAULT_LAWS,
    starts: int = 4,
) -> list[dict[str, Any]]:
    """One row per ω: K1 = ω², K2 = 2ζω (times I_n), bounds and conservativeness ratios.

    Ratios exact/theorem are None when the theorem gives 0; empirical/theorem1 per law when
    empirical_fn is given.
    """
    if not (zeta > 0.0 and math.isfinite(zeta)):
        raise ConfigError("zeta", zeta, "damping ratio must be a finite number > 0")
    rows = []
    for w in omegas:
        if not (w > 0.0 and math.isfinite(w)):
            raise ConfigError("omega", w, "natural frequency must be a finite number > 0 rad/s")
        k1, k2 = float(w) ** 2, 2.0 * zeta * float(w)
        rep = theory_report(k1, k2, n=n, lam=lam, varsigma=varsigma, empirical=empirical_fn is not None, empirical_fn=empirical_fn, laws=laws, starts=starts)
        h1, h2 = rep["theorem1"]["h_max_s"], rep["theorem2"]["h_max_s"]
        ex = rep["exact_delay_margin_s"]
        emp = rep["empirical_margin_s"]
        rows.append(
            {
                "omega": float(w),
                "zeta": float(zeta),
                "k1": k1,
                "k2": k2,
                "theorem1_h_max_s": h1,
                "theorem2_h_max_s": h2,
                "exact_delay_margin_s": ex,
                "empirical_margin_s": emp,
                "exact_over_theorem1": _ratio(ex, h1),
                "exact_over_theorem2": _ratio(ex, h2),
                "empirical_over_theorem1": None if emp is None else {law: _ratio(h, h1) for law, h in emp.items()},
                "empirical_over_theorem2": None if emp is None else {law: _ratio(h, h2) for law, h in emp.items()},
            }
        )
    return rows


def format_sweep_markdown(rows: list[dict[str, Any]]) -> str:
    """Markdown table of ``theory_sweep`` rows (for the README)."""
    laws: list[str] = []
    for r in rows:
        for law in r["empirical_margin_s"] or {}:
            if law not in laws:
                laws.append(law)
    head = ["ω (rad/s)", "K1", "K2", "Thm 1 h_max (s)", "Thm 2 h_max (s)", "exact margin (s)", "exact/Thm 1", "exact/Thm 2"]
    head += [f"empirical {law} (s)" for law in laws] + [f"empirical {law}/Thm 1" for law in laws]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        emp = r["empirical_margin_s"] or {}
        er = r["empirical_over_theorem1"] or {}
        cells = [
            f"{r['omega']:.4g}",
            f"{r['k1']:.4g}",
            f"{r['k2']:.4g}",
            _g(r["theorem1_h_max_s"]),
            "0 (infeasible)" if not r["theorem2_h_max_s"] else _g(r["theorem2_h_max_s"]),
            _g(r["exact_delay_margin_s"]),
            _g(r["exact_over_theorem1"]),
            _g(r["exact_over_theorem2"]),
        ]
        cells += [_g(emp.get(law)) for law in laws] + [_g(er.get(law)) for law in laws]
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)
