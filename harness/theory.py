"""Theory of a run's gains: Theorem 1/2 bounds, exact delay margin, optional empirical margin.

Composition over ``controller.theory`` (the empirical margin is injected as
``empirical_fn(k1, k2, law) -> float``, e.g. ``harness.sim.empirical_margin``); everything returned
is JSON-serialisable (floats, lists, None). Inputs are validated before any search starts.

``python -m harness.theory --scenario FILE --out FILE.json`` computes the report of a scenario's
gains in its own (low-priority) process for ``tarc-hil run``, off the run's critical path; results
are cached by gains in ``~/.cache/tarc-hil/theory/`` (``$XDG_CACHE_HOME`` respected), so a second
run with the same gains costs nothing.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tomllib
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from controller.errors import ConfigError
from controller.matrices import FloatArray, as_matrix
from controller.theory.kernel import kbar_of
from controller.theory.lmi import validate_gains

EmpiricalFn = Callable[[FloatArray, FloatArray, str], float]
"""(K1, K2, law) -> largest sampling interval h (s) at which the simulated loop stays stable."""

DEFAULT_LAWS: tuple[str, ...] = ("tdc", "ftdc", "tarc")

MAX_N = 64
"""The largest plant dimension ``theory_report`` takes: Theorem 1's search grows with it (about a
minute at n = 64 with a diagonal gains file, 2026-12-25: ``tarc-hil theory --gains-file`` of 64
joints), and scalar gains give every joint the same bounds whatever n."""
LONG_N = 16
"""From this plant dimension on the CLI says the report takes a while before computing it."""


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


def validate_estimator(lam: Any, varsigma: Any) -> None:
    """ConfigError (naming the value) unless Λ is an integer >= 2 and ς a finite number > 0 s."""
    if isinstance(lam, bool) or not isinstance(lam, (int, np.integer)) or lam < 2:
        raise ConfigError("lambda", lam, "Λ must be an integer >= 2 (the derivative order F-TDC/TARC need)")
    if not (isinstance(varsigma, (int, float)) and math.isfinite(varsigma) and varsigma > 0.0):
        raise ConfigError("varsigma", varsigma, "estimation window ς must be a finite number > 0 s")
    kbar_of(int(lam), float(varsigma))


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
    from controller.theory.margin import exact_delay_margin
    from controller.theory.theorem1 import theorem1_h_max
    from controller.theory.theorem2 import theorem2_h_max

    k1a, k2a = _as_gains(k1, k2, n)
    if k1a.shape[0] > MAX_N:
        raise ConfigError("n", int(k1a.shape[0]), f"plant dimension (of K1, K2) must be at most {MAX_N}: Theorem 1's "
                                                   "search grows with it (about a minute at 64)")
    validate_estimator(lam, varsigma)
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
    omegas = list(omegas)
    bad = [w for w in omegas if not (w > 0.0 and math.isfinite(w))]
    if bad:
        raise ConfigError("omega", bad[0], "natural frequency must be a finite number > 0 rad/s")
    validate_estimator(lam, varsigma)
    rows = []
    for w in omegas:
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




# ----------------------------------------------------------------------------- a run's theory
def cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "tarc-hil" / "theory"


def scenario_theory_inputs(scenario: Any) -> dict[str, Any]:
    """What a run's theory depends on: gains, dimension, Λ, ς (resolved), and the search starts."""
    c = scenario.controller
    return {"k1": as_matrix(c.k1, scenario.n, "k1").tolist(), "k2": as_matrix(c.k2, scenario.n, "k2").tolist(),
            "n": scenario.n, "lam": int(c.estimator.lam), "varsigma": float(c.estimator.window_for(scenario.h_s)),
            "starts": 6, "version": CACHE_VERSION}


CACHE_VERSION = 1
"""Bumped when the report's content changes, so old cache entries are not reused."""


def cache_key(inputs: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(inputs, sort_keys=True).encode()).hexdigest()[:24]


def cached_theory(inputs: dict[str, Any]) -> dict[str, Any] | None:
    """The cached ``extract_theory`` entry for these inputs, or None."""
    path = cache_dir() / f"{cache_key(inputs)}.json"
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("inputs") == inputs else None


def extract_theory(report: dict[str, Any]) -> dict[str, Any]:
    """The summary's ``theory`` entry from a ``theory_report`` dict."""
    return {"theorem1_h_max_s": report["theorem1"]["h_max_s"],
            "theorem2_h_max_s": report["theorem2"]["h_max_s"],
            "theorem2_reason": report["theorem2"].get("reason"),
            "exact_delay_margin_s": report.get("exact_delay_margin_s"), "report": report}


def compute_run_theory(inputs: dict[str, Any]) -> dict[str, Any]:
    """The run's theory entry ({"inputs", "theory"}), computed and stored in the cache."""
    report = theory_report(inputs["k1"], inputs["k2"], n=inputs["n"], lam=inputs["lam"], varsigma=inputs["varsigma"],
                           starts=inputs["starts"])
    entry = {"inputs": inputs, "theory": extract_theory(report)}
    _write_atomic(cache_dir() / f"{cache_key(inputs)}.json", entry)
    return entry


def _write_atomic(path: Path, data: dict[str, Any]) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(json.dumps(data), encoding="utf-8")
        os.replace(tmp, path)
    except OSError:
        pass  # a read-only home: no cache, the result still goes to --out


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m harness.theory --scenario FILE --out FILE.json``: a run's theory, in its own process."""
    import argparse

    from harness.scenario import load_scenario

    ap = argparse.ArgumentParser(prog="python -m harness.theory", description=main.__doc__)
    ap.add_argument("--scenario", required=True, help="the run's resolved scenario (TOML)")
    ap.add_argument("--out", required=True, help="where to write the result (JSON)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    try:
        inputs = scenario_theory_inputs(load_scenario(args.scenario))
        entry = cached_theory(inputs) or compute_run_theory(inputs)
    except Exception as exc:  # reported in the run's summary, never a traceback
        out.write_text(json.dumps({"error": f"{type(exc).__name__}: {exc}"}), encoding="utf-8")
        return 1
    tmp = out.with_suffix(".tmp")
    tmp.write_text(json.dumps(entry), encoding="utf-8")
    os.replace(tmp, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
