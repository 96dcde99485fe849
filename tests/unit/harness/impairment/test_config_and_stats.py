"""Configuration rules (one ConfigError naming every problem), TOML round trip, delay statistics."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest
import tomli_w

from controller.errors import ConfigError
from harness.impairment import (
    DelayTrace,
    FourStateLoss,
    GilbertElliottLoss,
    ImpairmentConfig,
    ImpairmentInputError,
    LinkConfig,
    LinkModel,
    OutageWindow,
    RateLimit,
    delay_statistics,
)
from harness.impairment import config as config_module


def _error(**kwargs: object) -> ConfigError:
    with pytest.raises(ConfigError) as e:
        ImpairmentConfig(**kwargs)  # type: ignore[arg-type]
    return e.value


@pytest.mark.parametrize("kwargs,name,rule", [
    ({"delay_s": -0.001}, "delay_s", "finite number of seconds >= 0"),
    ({"jitter_s": math.inf}, "jitter_s", "finite number of seconds >= 0"),
    ({"loss_pct": 101}, "loss_pct", "percentage"),
    ({"duplicate_pct": -1}, "duplicate_pct", "percentage"),
    ({"jitter_correlation_pct": math.nan}, "jitter_correlation_pct", "percentage"),
    ({"reorder_gap": 0}, "reorder_gap", ">= 1"),
    ({"queue_limit": 0}, "queue_limit", ">= 1 message"),
    ({"reorder_pct": 10}, "reorder_pct", "needs some delay"),
    ({"delay_s": 0.01, "reorder_gap": 3}, "reorder_gap", "needs reorder_pct > 0"),
    ({"loss_pct": 1, "loss_model": {"kind": "gilbert_elliott", "p_pct": 1}}, "loss_pct", "not both"),
    ({"loss_correlation_pct": 5, "loss_model": {"kind": "four_state", "p13_pct": 1}}, "loss_correlation_pct", "own memory"),
    ({"delay_s": 0.01, "trace": {"delays_s": [0.001]}}, "trace", "replaces the delay"),
    ({"jitter_dist": "lognormal"}, "jitter_dist", "uniform"),
    ({"delay_ms": 5}, "delay_ms", "unknown key: the keys here are correlation_model, delay_s,"),
    ({"loss_pct": "lots"}, "loss_pct", "number"),
    ({"rate": {"rate_bytes_per_s": 0}}, "rate.rate_bytes_per_s", ">= 1 byte/s"),
    ({"outages": [{"start_s": -1, "duration_s": 0}]}, "outages.0.start_s", ">= 0"),
    ({"outages": [{"start_s": 1, "duration_s": 0}]}, "outages.0.duration_s", "> 0"),
    ({"loss_model": {"kind": "gilbert_elliott", "p_pct": 120}}, "loss_model.gilbert_elliott.p_pct", "percentage"),
    ({"loss_model": {"kind": "four_state", "p13_pct": 60, "p14_pct": 50}}, "p14_pct", "p13 + p14"),
    ({"loss_model": {"kind": "four_state", "p13_pct": 10, "p31_pct": 80, "p32_pct": 30}}, "p32_pct", "p31 + p32"),
    ({"trace": {"delays_s": [0.001, -0.5]}}, "trace.delays_s[1]", ">= 0"),
    ({"trace": {"delays_s": []}}, "trace.delays_s", "at least one entry"),
    ({"trace": {"at_end": "wrap"}}, "trace.delays_s", "delays_s or csv_path"),
    ({"trace": {"csv_path": ""}}, "trace.csv_path", "must name a CSV file"),
])
def test_bad_config_names_value_and_rule(kwargs: dict, name: str, rule: str) -> None:
    e = _error(**kwargs)
    assert any(n.endswith(name) or n == name for n, _, _ in e.problems), e.problems
    assert rule in str(e), str(e)


def test_every_problem_is_reported_at_once() -> None:
    e = _error(delay_s=-1.0, loss_pct=150.0, queue_limit=0)
    assert {n for n, _, _ in e.problems} == {"delay_s", "loss_pct", "queue_limit"}
    assert "delay_s=-1.0" in str(e) and "loss_pct=150.0" in str(e)


def test_defaults_are_no_impairment() -> None:
    cfg = ImpairmentConfig()
    assert cfg.is_identity and cfg.jitter_dist == "uniform" and cfg.queue_limit == 1000
    m = LinkModel(cfg, seed=0)
    assert [m.offer(t) for t in range(0, 5000, 7)] == [[t] for t in range(0, 5000, 7)]
    assert not ImpairmentConfig(delay_s=0.001).is_identity


def test_loss_model_defaults_follow_tc_netem() -> None:
    ge = GilbertElliottLoss(p_pct=3)
    assert ge.r_resolved_pct == 97 and ge.one_minus_h_pct == 100 and ge.one_minus_k_pct == 0
    fs = FourStateLoss(p13_pct=4)
    assert fs.p31_resolved_pct == 96 and fs.p32_pct == 0 and fs.p23_pct == 100 and fs.p14_pct == 0


def test_link_config_toml_round_trip() -> None:
    """The example of the config module's docstring parses, and a dump round-trips through TOML."""
    doc = config_module.__doc__ or ""
    example = doc.split("::", 1)[1].split("Bad values", 1)[0]
    text = "\n".join(line[4:] for line in example.splitlines())
    links = [LinkConfig(**entry) for entry in tomllib.loads(text)["links"]]
    wan = links[0]
    assert wan.name == "wan" and wan.directions() == ("sensors", "commands")
    assert isinstance(wan.loss_model, GilbertElliottLoss) and wan.loss_model.r_pct == 25
    assert wan.rate == RateLimit(rate_bytes_per_s=125000) and wan.outages == (OutageWindow(start_s=5.0, duration_s=0.5),)
    again = tomllib.loads(tomli_w.dumps({"links": [wan.model_dump(exclude_none=True)]}))["links"][0]
    assert LinkConfig(**again) == wan
    assert wan.impairment().model_dump() == {k: v for k, v in wan.model_dump().items() if k not in ("name", "direction")}


def test_trace_nan_round_trips_through_toml() -> None:
    cfg = ImpairmentConfig(trace=DelayTrace(delays_s=(0.001, math.nan)))
    back = ImpairmentConfig(**tomllib.loads(tomli_w.dumps(cfg.model_dump(exclude_none=True))))
    assert back.trace is not None and back.trace.delays_s is not None
    assert back.trace.delays_s[0] == 0.001 and math.isnan(back.trace.delays_s[1])


def test_link_name_is_a_key_segment() -> None:
    with pytest.raises(ConfigError, match="name"):
        LinkConfig(name="a/b")
    assert LinkConfig(direction="commands").directions() == ("commands",)


# -- delay statistics -----------------------------------------------------------------------------


def test_delay_statistics_by_hand() -> None:
    s = delay_statistics([0.004, 0.001, 0.003, 0.002])
    assert s.count == 4
    assert s.mean == pytest.approx(0.0025)
    assert s.std == pytest.approx(math.sqrt(((1.5**2 + 0.5**2) * 2) / 3) * 1e-3)  # n-1
    assert s.p50 == pytest.approx(0.0025)
    assert s.p99 == pytest.approx(0.001 + 0.99 * 3 * 0.001)  # linear: rank 0.99·(n-1) = 2.97
    assert s.max == 0.004
    assert set(s.as_dict()) == {"mean", "std", "p50", "p99", "max"}


def test_delay_statistics_edge_cases() -> None:
    empty = delay_statistics([])
    assert empty.count == 0 and empty.as_dict() == dict.fromkeys(("mean", "std", "p50", "p99", "max"))
    one = delay_statistics(np.array([0.002]))
    assert one.std == 0.0 and one.p99 == 0.002
    assert delay_statistics([-0.001, 0.001]).mean == 0.0  # negative delays (clock offset) are data
    with pytest.raises(ImpairmentInputError, match=r"delays_s\[1\]=nan"):
        delay_statistics([0.001, math.nan, math.inf])


def test_delay_statistics_of_a_model_run() -> None:
    """The helper on a link's measured delays: uniform 20 ± 5 ms → mean 20 ms, std 5/√3 ms,
    within 4 SE (n = 4000), max below 25 ms."""
    m = LinkModel(ImpairmentConfig(delay_s=0.02, jitter_s=0.005), seed=1)
    delays = [(m.offer(k * 1_000_000)[0] - k * 1_000_000) / 1e9 for k in range(4000)]
    s = delay_statistics(delays)
    sd = 0.005 / math.sqrt(3)
    assert s.mean is not None and abs(s.mean - 0.02) <= 4 * sd / math.sqrt(4000)
    assert s.std is not None and abs(s.std - sd) <= 4 * sd * math.sqrt(0.2 / 4000)
    assert s.max is not None and s.max < 0.025 and s.p50 is not None and s.p99 is not None and s.p50 < s.p99
