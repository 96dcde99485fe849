"""The NTP arithmetic of the clock exchange and who takes part in it."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from harness.wire.clock_sync import ClockEstimator, ClockRound, clock_pair, echo_stream, probe_stream
from harness.wire.plan import PlanNode, PlanPort, RunPlan, standard_plan


def round_for(delta_ns: int, t1_ns: int, d1_ns: int, server_ns: int, d2_ns: int) -> ClockRound:
    """The four stamps of one round: client clock = server clock + delta_ns; the probe takes d1,
    the server holds it server_ns, the echo takes d2."""
    t2 = t1_ns + d1_ns - delta_ns
    t3 = t2 + server_ns
    t4 = t3 + delta_ns + d2_ns
    return ClockRound(t1_ns, t2, t3, t4)


def test_offset_and_round_trip_of_one_round() -> None:
    r = round_for(delta_ns=-5_000_000_000, t1_ns=10_000_000_000, d1_ns=100_000, server_ns=40_000, d2_ns=300_000)
    assert r.round_trip_ns == 400_000  # d1 + d2: the server's 40 µs are not on the wire
    assert r.offset_ns == -5_000_000_000 + 100_000  # Δ + (d2 − d1)/2
    sym = round_for(delta_ns=7_123, t1_ns=1_000_000, d1_ns=250_000, server_ns=1_000_000, d2_ns=250_000)
    assert sym.offset_ns == 7_123 and sym.round_trip_ns == 500_000


@settings(max_examples=300, deadline=None)
@given(delta=st.integers(-10**12, 10**12), d1=st.integers(0, 10**8), d2=st.integers(0, 10**8),
       hold=st.integers(0, 10**8))
def test_the_estimate_is_within_half_the_round_trip_whatever_the_asymmetry(delta: int, d1: int, d2: int,
                                                                           hold: int) -> None:
    r = round_for(delta, 10**13, d1, hold, d2)
    assert r.round_trip_ns == d1 + d2
    assert abs(r.offset_ns - delta) <= (r.round_trip_ns + 1) // 2


def test_the_round_with_the_smallest_round_trip_wins_and_bad_rounds_are_discarded() -> None:
    est = ClockEstimator()
    assert est.best is None and est.offset_ns is None and est.round_trip_ns is None
    delta = 3_000_000_000
    for t1, d1, d2 in ((1_000_000, 900_000, 100_000), (2_000_000, 60_000, 80_000), (3_000_000, 50_000, 500_000)):
        r = round_for(delta, t1, d1, 10_000, d2)
        assert est.add(r.t1_ns, r.t2_ns, r.t3_ns, r.t4_ns)
    assert est.round_trip_ns == 140_000
    assert est.offset_ns == delta + 10_000
    # an answer sent before the probe arrived, or a negative round trip: not from honest clocks
    assert not est.add(5_000_000, 10, 5, 5_100_000)  # t3 < t2
    assert not est.add(5_000_000, 10, 2_000_000, 5_100_000)  # δ = 0.1 ms − 2 ms < 0
    assert est.discarded == 2 and len(est.rounds) == 3
    assert est.round_trip_ns == 140_000
    # the rule on its own (the client also applies it to echoes after its exchange ended)
    assert round_for(delta, 1_000_000, 60_000, 10_000, 80_000).honest
    assert not ClockRound(5_000_000, 10, 5, 5_100_000).honest
    assert not ClockRound(5_000_000, 10, 2_000_000, 5_100_000).honest
    assert not ClockRound(5_000_000, 10, 10, 4_999_999).honest  # the echo before its probe


def test_the_pair_is_the_sensor_consumer_and_its_publisher() -> None:
    assert clock_pair(standard_plan("r")) == ("controller", "plant")
    bridge = RunPlan(rig="r", nodes=[PlanNode(name="bridge", role="bridge"), PlanNode(name="controller", role="controller")],
                     ports=[PlanPort(stream="sensors/wheels", topic="sensors/wheels", publisher="bridge",
                                     consumers=["controller"])])
    assert clock_pair(bridge) == ("controller", "bridge")
    lonely = RunPlan(rig="r", nodes=[PlanNode(name="plant", role="plant")],
                     ports=[PlanPort(stream="sensors/wheels", topic="sensors/wheels", publisher="plant")])
    assert clock_pair(lonely) is None
    assert probe_stream("plant") == "clock/probe/plant" and echo_stream("controller") == "clock/echo/controller"
