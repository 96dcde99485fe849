"""Reordering with gap, the reorder count, outages, rate limiting and trace-driven delay."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from controller.errors import ConfigError
from harness.impairment import (
    DelayTrace,
    ImpairmentConfig,
    LinkModel,
    OutageWindow,
    RateLimit,
    ReorderTracker,
    load_trace_files,
    read_delay_trace_csv,
)
from tests.unit.harness.impairment.helpers import MS, binomial_ok

# -- reordering ---------------------------------------------------------------------------------


def test_reorder_100pct_gap_5_sends_every_fifth_at_once() -> None:
    """tc-netem(8): "reorder 100% gap 5" with delay 10 ms: messages 5, 10, 15, … sent at once."""
    m = LinkModel(ImpairmentConfig(delay_s=0.01, reorder_pct=100, reorder_gap=5), seed=1)
    for k in range(200):
        t = k * MS
        assert m.offer(t) == ([t] if (k + 1) % 5 == 0 else [t + 10 * MS])
    assert m.counters.sent_at_once == 40


def test_reorder_gap_rule_with_probability() -> None:
    """gap G, probability P: after a send-at-once (and at the start) the next G-1 messages are
    always delayed; from then on each is sent at once with probability P. So each run of delayed
    messages is (G-1) + F with F ~ Geometric failures: P(F = f) = (1-P)^f·P, mean (1-P)/P,
    SE sqrt(1-P)/P/sqrt(runs)."""
    g, p, n = 4, 0.3, 30000
    m = LinkModel(ImpairmentConfig(delay_s=0.01, reorder_pct=p * 100, reorder_gap=g), seed=2)
    at_once = np.array([m.offer(k * MS) == [k * MS] for k in range(n)])
    idx = np.flatnonzero(at_once)
    runs = np.diff(np.concatenate(([-1], idx))) - 1  # delayed messages before each send-at-once
    assert runs.min() >= g - 1
    f = runs - (g - 1)
    assert abs(f.mean() - (1 - p) / p) <= 4 * math.sqrt(1 - p) / p / math.sqrt(f.size)
    assert binomial_ok(int(np.sum(f == 0)), f.size, p)
    assert m.counters.sent_at_once == idx.size


def test_reorder_gap_1_is_independent_with_probability() -> None:
    n, p = 20000, 0.25
    m = LinkModel(ImpairmentConfig(delay_s=0.01, reorder_pct=p * 100), seed=3)
    at_once = sum(m.offer(k * MS) == [k * MS] for k in range(n))
    assert binomial_ok(at_once, n, p)


def _delivery_order(fates: list) -> list[int]:
    """Copies in the contract's order (time, offer index, copy); first copies only."""
    firsts = [(f.times_ns[0], f.index) for f in fates if f.times_ns]
    return [i for _, i in sorted(firsts)]


@pytest.mark.parametrize("cfg", [
    ImpairmentConfig(delay_s=0.01, reorder_pct=25),
    ImpairmentConfig(delay_s=0.02, jitter_s=0.01, jitter_dist="normal", loss_pct=5, duplicate_pct=5),
    ImpairmentConfig(delay_s=0.01, reorder_pct=10, reorder_gap=3, rate=RateLimit(rate_bytes_per_s=200_000)),
])
def test_reordered_counter_equals_a_receivers_rfc4737_count(cfg: ImpairmentConfig) -> None:
    m = LinkModel(cfg, seed=4)
    fates = [m.decide(k * MS, 100) for k in range(5000)]
    tracker = ReorderTracker()
    flagged = {i for i in _delivery_order(fates) if tracker.observe(i)}
    overtaken = {i for f in fates for i in f.overtaken}
    assert m.counters.reordered == tracker.reordered == len(flagged) > 0
    assert overtaken == flagged


def test_reorder_immediate_message_overtakes_the_delayed_ones() -> None:
    """delay 10 ms, a message every 1 ms: one sent at once overtakes the 9 still in flight
    (the one sent 10 ms earlier arrives at the same instant and, being earlier, first)."""
    m = LinkModel(ImpairmentConfig(delay_s=0.01, reorder_pct=100, reorder_gap=20), seed=5)
    fates = [m.decide(k * MS) for k in range(20)]
    assert fates[19].times_ns == (19 * MS,)
    assert fates[19].overtaken == tuple(range(10, 19))


# -- outages ------------------------------------------------------------------------------------


def test_outage_windows_lose_exactly_what_is_sent_inside() -> None:
    """Windows [1.0, 1.5) s and [3.0, 3.25) s after the link's start (7 s): every message sent
    inside is lost (start inclusive, end exclusive), nothing else; messages in flight arrive."""
    t_start = 7_000_000_000
    windows = (OutageWindow(start_s=1.0, duration_s=0.5), OutageWindow(start_s=3.0, duration_s=0.25))
    m = LinkModel(ImpairmentConfig(delay_s=0.02, outages=windows), seed=6, t_start_ns=t_start)
    lost = set()
    for k in range(-100, 4000):
        t = t_start + k * MS
        times = m.offer(t)
        if not times:
            lost.add(k)
        else:
            assert times == [t + 20 * MS]
    expected = set(range(1000, 1500)) | set(range(3000, 3250))
    assert lost == expected
    assert m.counters.lost_outage == len(expected) == m.counters.lost


# -- rate ----------------------------------------------------------------------------------------


def test_rate_under_load_adds_serialisation() -> None:
    """10 kB/s, 100-byte messages: 10 ms on the link each; sent every 20 ms, nothing queues:
    delivery = send + delay + 10 ms."""
    m = LinkModel(ImpairmentConfig(delay_s=0.005, rate=RateLimit(rate_bytes_per_s=10_000)), seed=7)
    for k in range(100):
        t = k * 20 * MS
        assert m.offer(t, 100) == [t + 15 * MS]


def test_rate_overload_caps_throughput_and_queues() -> None:
    """Sent every 5 ms (twice the capacity): messages leave back to back, 10 ms apart, so the
    throughput is exactly the rate and the queue (and the delay) grows by 5 ms per message."""
    m = LinkModel(ImpairmentConfig(rate=RateLimit(rate_bytes_per_s=10_000)), seed=8)
    arrivals = [m.offer(k * 5 * MS, 100)[0] for k in range(200)]
    assert arrivals == [(k + 1) * 10 * MS for k in range(200)]
    # held at t = 995 ms: messages k with (k+1)·10 ms > 995 ms, i.e. k = 99 … 199
    assert m.in_flight == 101
    throughput = 199 * 100 / ((arrivals[-1] - arrivals[0]) / 1e9)
    assert throughput == pytest.approx(10_000)


def test_rate_queue_limit_drops_and_caps_the_backlog() -> None:
    limit = 10
    m = LinkModel(ImpairmentConfig(rate=RateLimit(rate_bytes_per_s=10_000), queue_limit=limit), seed=9)
    arrivals = []
    for k in range(400):
        times = m.offer(k * 5 * MS, 100)
        assert m.in_flight <= limit
        arrivals += times
    c = m.counters
    assert c.lost_queue > 0 and c.lost == c.lost_queue
    assert np.all(np.diff(arrivals) >= 10 * MS)
    # in steady state one message in two is dropped (2× overload)
    assert c.lost_queue == pytest.approx(200, abs=limit + 1)


def test_rate_packet_overhead_and_delay_bonus() -> None:
    """overhead -50 B: a 100-byte message takes 5 ms. With delay 30 ms and a queue, netem takes
    the last queued message as reference and subtracts the time already waited from the delay:
    delivery_k = max(delivery_{k-1}, send_k + delay) + serialisation."""
    cfg = ImpairmentConfig(delay_s=0.03, rate=RateLimit(rate_bytes_per_s=10_000, packet_overhead_bytes=-50))
    m = LinkModel(cfg, seed=10)
    last = None
    for k in range(100):
        t = k * 2 * MS
        expected = (t + 30 * MS if last is None else max(last, t + 30 * MS)) + 5 * MS
        assert m.offer(t, 100) == [expected]
        last = expected


def test_rate_keeps_jittered_messages_in_order() -> None:
    m = LinkModel(ImpairmentConfig(delay_s=0.02, jitter_s=0.01, rate=RateLimit(rate_bytes_per_s=1_000_000)), seed=11)
    arrivals = [m.offer(k * MS, 100)[0] for k in range(2000)]
    assert arrivals == sorted(arrivals) and m.counters.reordered == 0


# -- trace ---------------------------------------------------------------------------------------

TRACE = (0.001, 0.005, math.nan, 0.002)


@pytest.mark.parametrize("at_end,after", [
    ("wrap", lambda k: TRACE[k % 4]),
    ("hold_last", lambda k: TRACE[-1]),
    ("lose", lambda k: math.nan),
])
def test_trace_delays_are_applied_in_order(at_end: str, after) -> None:
    m = LinkModel(ImpairmentConfig(trace=DelayTrace(delays_s=TRACE, at_end=at_end)), seed=12)
    for k in range(12):
        t = k * 10 * MS
        d = TRACE[k] if k < 4 else after(k)
        assert m.offer(t) == ([] if math.isnan(d) else [t + round(d * 1e9)])
    lost = sum(math.isnan(TRACE[k] if k < 4 else after(k)) for k in range(12))
    assert m.counters.lost_trace == lost == m.counters.lost


def test_trace_from_measured_delays_replays_an_earlier_run() -> None:
    measured = [0.0021, None, 0.0034, 0.0005]
    m = LinkModel(ImpairmentConfig(trace=DelayTrace.from_measured(measured, at_end="lose")), seed=0)
    got = [m.offer(k * MS) for k in range(5)]
    assert got == [[MS * 0 + 2_100_000], [], [2 * MS + 3_400_000], [3 * MS + 500_000], []]


def test_trace_with_duplication_gives_both_copies_the_entry() -> None:
    m = LinkModel(ImpairmentConfig(trace=DelayTrace(delays_s=(0.004,)), duplicate_pct=100), seed=0)
    assert m.offer(0) == [4 * MS, 4 * MS]


def test_trace_csv(tmp_path: Path) -> None:
    f = tmp_path / "run.csv"
    f.write_text("seq,delay_s\n0,0.001\n1,0.005\n2,\n3,0.002\n", encoding="utf-8")
    assert read_delay_trace_csv(f)[:2] == (0.001, 0.005)
    cfg = ImpairmentConfig(trace=DelayTrace(csv_path="run.csv"))
    with pytest.raises(ConfigError, match="load_trace_files"):
        LinkModel(cfg, seed=0)
    loaded = load_trace_files(cfg, tmp_path)
    assert loaded.trace is not None and loaded.trace.csv_path == "run.csv"
    a = LinkModel(loaded, seed=0)
    b = LinkModel(ImpairmentConfig(trace=DelayTrace(delays_s=TRACE)), seed=0)
    assert [a.offer(k * MS) for k in range(9)] == [b.offer(k * MS) for k in range(9)]


def test_trace_csv_errors_name_file_row_and_rule(tmp_path: Path) -> None:
    f = tmp_path / "bad.csv"
    f.write_text("delay_s\n0.001\nfast\n-0.002\n", encoding="utf-8")
    with pytest.raises(ConfigError) as e:
        read_delay_trace_csv(f)
    text = str(e.value)
    assert "bad.csv:3.delay_s='fast'" in text and "bad.csv:4.delay_s='-0.002'" in text and ">= 0" in text
    with pytest.raises(ConfigError, match="column"):
        read_delay_trace_csv(f, column="latency")
    with pytest.raises(ConfigError, match="existing CSV file"):
        read_delay_trace_csv(tmp_path / "missing.csv")
    (tmp_path / "empty.csv").write_text("delay_s\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="no rows"):
        read_delay_trace_csv(tmp_path / "empty.csv")


def test_a_trace_row_that_ends_before_the_delay_column_is_named_not_taken_for_a_loss(tmp_path: Path) -> None:
    """Only an empty cell or nan is a lost message: a short row (a truncated or hand-edited file) has no
    delay at all, and used to become a loss in silence."""
    f = tmp_path / "short.csv"
    f.write_text("seq,delay_s\n1,0.001\n2\n3,\n", encoding="utf-8")
    with pytest.raises(ConfigError) as e:
        read_delay_trace_csv(f)
    assert [(n, v) for n, v, _ in e.value.problems] == [("short.csv:3.delay_s", None)], e.value.problems
    assert "ends before this column" in str(e.value)


def test_a_trace_file_that_is_no_utf8_csv_is_a_config_error_naming_the_file(tmp_path: Path) -> None:
    latin = tmp_path / "latin.csv"
    latin.write_bytes(b"delay_s,note\n0.001,caf\xe9\n")  # Latin-1, not UTF-8
    with pytest.raises(ConfigError) as e:
        read_delay_trace_csv(latin)
    assert e.value.name == "trace.csv_path" and e.value.value == str(latin) and "UTF-8" in e.value.rule
    unclosed = tmp_path / "unclosed.csv"
    unclosed.write_text('delay_s\n"0.001\n' + "0.002\n" * 30000, encoding="utf-8")  # one quoted field past csv's limit
    with pytest.raises(ConfigError) as e:
        read_delay_trace_csv(unclosed)
    assert e.value.name == "trace.csv_path" and "field larger than field limit" in e.value.rule


def test_a_utf8_trace_with_a_byte_order_mark_reads_its_header(tmp_path: Path) -> None:
    """A spreadsheet's "CSV UTF-8" starts with a BOM: the header was read as '\\ufeffdelay_s', no column delay_s."""
    bom = tmp_path / "excel.csv"
    bom.write_bytes(b"\xef\xbb\xbfdelay_s,seq\r\n0.001,1\r\n,2\r\n")
    got = read_delay_trace_csv(bom)
    assert got[0] == 0.001 and math.isnan(got[1]) and len(got) == 2
