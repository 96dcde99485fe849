"""Typed, frozen configuration of a link's impairment (one direction) and of a scenario link.

Every field has a unit in its name and a default that means "no impairment"; percentages are
in percent (0..100, as tc writes them), times in seconds, sizes in bytes. A scenario holds a
list of links (``[[links]]`` in TOML)::

    [[links]]
    name = "wan"
    direction = "both"          # sensors | commands | both
    delay_s = 0.010
    jitter_s = 0.002
    jitter_dist = "paretonormal"
    jitter_correlation_pct = 25
    duplicate_pct = 0.5
    reorder_pct = 5
    reorder_gap = 3
    [links.loss_model]
    kind = "gilbert_elliott"
    p_pct = 1
    r_pct = 25
    [links.rate]
    rate_bytes_per_s = 125000
    [[links.outages]]
    start_s = 5.0
    duration_s = 0.5

Bad values raise one ``ConfigError`` naming every field, its value and the rule it breaks.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Annotated, Literal

from pydantic import Field, model_validator

from controller.errors import ConfigError
from controller.types import ValidatedModel

JitterDistribution = Literal["uniform", "normal", "pareto", "paretonormal"]
CorrelationModel = Literal["rank", "netem"]
Direction = Literal["sensors", "commands", "both"]
TraceEnd = Literal["wrap", "hold_last", "lose"]

JITTER_DISTRIBUTIONS: tuple[JitterDistribution, ...] = ("uniform", "normal", "pareto", "paretonormal")
DIRECTIONS: tuple[Direction, ...] = ("sensors", "commands", "both")


def _percent_problems(model: object, names: Sequence[str], prefix: str = "") -> list[ConfigError]:
    out = []
    for name in names:
        value = getattr(model, name)
        if not (math.isfinite(value) and 0.0 <= value <= 100.0):
            out.append(ConfigError(prefix + name, value, "must be a percentage, a finite number in [0, 100]"))
    return out


def _seconds_problem(name: str, value: float, *, positive: bool = False) -> ConfigError | None:
    ok = math.isfinite(value) and (value > 0.0 if positive else value >= 0.0)
    if ok:
        return None
    return ConfigError(name, value, f"must be a finite number of seconds {'> 0' if positive else '>= 0'}")


def _raise_all(problems: list[ConfigError]) -> None:
    if problems:
        raise ConfigError.collect(problems)


class GilbertElliottLoss(ValidatedModel):
    """Gilbert–Elliott burst loss, netem's ``loss gemodel p [r [1-h [1-k]]]`` (tc-netem(8)).

    Two states, Good and Bad. Each message: the state moves Good→Bad with probability p or
    Bad→Good with probability r, and the message is lost with the probability of the state it
    arrived in: 1-k in Good, 1-h in Bad (``loss_gilb_ell()``). Defaults as tc-netem(8) states
    them: r = 1 - p, 1-h = 100 %, 1-k = 0 %, which make (p alone) the Bernoulli model, (p, r) the
    simple Gilbert model, (p, r, 1-h) the Gilbert model. With 1-h = 100 % and 1-k = 0 %, bursts
    are geometric with mean 1/r messages, gaps geometric with mean 1/p, and the loss rate is
    p/(p + r).
    """

    kind: Literal["gilbert_elliott"] = "gilbert_elliott"
    p_pct: float = Field(description="Good→Bad transition probability per message, %")
    r_pct: float | None = Field(None, description="Bad→Good transition probability, %; None = 100 - p_pct")
    one_minus_h_pct: float = Field(100.0, description="loss probability in the Bad state (1-h), %")
    one_minus_k_pct: float = Field(0.0, description="loss probability in the Good state (1-k), %")

    @model_validator(mode="after")
    def _check(self) -> GilbertElliottLoss:
        _raise_all(_percent_problems(self, ("p_pct", "one_minus_h_pct", "one_minus_k_pct")
                                     + (("r_pct",) if self.r_pct is not None else ())))
        return self

    @property
    def r_resolved_pct(self) -> float:
        return 100.0 - self.p_pct if self.r_pct is None else self.r_pct


class FourStateLoss(ValidatedModel):
    """The 4-state Markov loss model of Salsano et al., netem's ``loss state p13 [p31 [p32 [p23 [p14]]]]``.

    States: 1 = received in a gap, 2 = received within a burst, 3 = lost within a burst,
    4 = isolated loss. A message is lost when the chain, stepped once for it, lands in state 3 or
    4 (``loss_4state()``). From 1: to 3 with p13, to 4 with p14, else stay; from 2: to 3 with
    p23, else stay; from 3: to 2 with p32, to 1 with p31, else stay; from 4: back to 1. Defaults
    as tc sets them: p31 = 100 - p13, p32 = 0, p23 = 100, p14 = 0 (p13 alone = Bernoulli).
    """

    kind: Literal["four_state"] = "four_state"
    p13_pct: float
    p31_pct: float | None = Field(None, description="None = 100 - p13_pct")
    p32_pct: float = 0.0
    p23_pct: float = 100.0
    p14_pct: float = 0.0

    @model_validator(mode="after")
    def _check(self) -> FourStateLoss:
        names = ("p13_pct", "p32_pct", "p23_pct", "p14_pct") + (("p31_pct",) if self.p31_pct is not None else ())
        problems = _percent_problems(self, names)
        if not problems:
            if self.p13_pct + self.p14_pct > 100.0:
                problems.append(ConfigError("p14_pct", self.p14_pct,
                                            f"p13 + p14 must be <= 100 % (leaving state 1); p13 = {self.p13_pct}"))
            if self.p31_resolved_pct + self.p32_pct > 100.0:
                problems.append(ConfigError("p32_pct", self.p32_pct,
                                            f"p31 + p32 must be <= 100 % (leaving state 3); p31 = {self.p31_resolved_pct}"))
        _raise_all(problems)
        return self

    @property
    def p31_resolved_pct(self) -> float:
        return 100.0 - self.p13_pct if self.p31_pct is None else self.p31_pct


LossModel = Annotated[GilbertElliottLoss | FourStateLoss, Field(discriminator="kind")]


class OutageWindow(ValidatedModel):
    """The link is down for [start, start + duration), measured from the link's start time."""

    start_s: float = Field(description="start, s after the link's start time")
    duration_s: float = Field(description="length, s (> 0)")

    @model_validator(mode="after")
    def _check(self) -> OutageWindow:
        _raise_all([p for p in (_seconds_problem("start_s", self.start_s),
                                _seconds_problem("duration_s", self.duration_s, positive=True)) if p])
        return self


class RateLimit(ValidatedModel):
    """netem's ``rate RATE [PACKETOVERHEAD]``: serialisation at ``rate_bytes_per_s`` behind a queue.

    A message of s bytes occupies the link for (s + packet_overhead_bytes)·10⁹ // rate ns
    (``packet_time_ns()``); it starts after the last message still queued has left.
    """

    rate_bytes_per_s: int = Field(description="link rate, bytes/s (tc writes bits: 1 Mbit = 125000 B/s)")
    packet_overhead_bytes: int = Field(0, description="added to every message's size, bytes; may be negative")

    @model_validator(mode="after")
    def _check(self) -> RateLimit:
        if self.rate_bytes_per_s < 1:
            raise ConfigError("rate_bytes_per_s", self.rate_bytes_per_s, "must be an integer >= 1 byte/s")
        return self


class DelayTrace(ValidatedModel):
    """A per-message delay series replacing delay + jitter: message k (k-th offered) gets entry k.

    ``delays_s`` holds the series (NaN = that message is lost, cause "trace"); or ``csv_path``
    names a CSV file with a header and a column ``column`` of delays in s (empty or ``nan`` = lost),
    read by ``load_trace_files`` before a model is built (the model itself does no I/O).
    ``at_end`` says what messages past the end get: "wrap" starts again at entry 0, "hold_last"
    repeats the last entry, "lose" loses them (cause "trace").
    """

    delays_s: tuple[float, ...] | None = Field(None, description="per-message delays, s; NaN = lost")
    csv_path: str | None = Field(None, description="CSV file (relative to the scenario's folder)")
    column: str = Field("delay_s", description="CSV column holding the delays, s")
    at_end: TraceEnd = "wrap"

    @model_validator(mode="after")
    def _check(self) -> DelayTrace:
        problems: list[ConfigError] = []
        if self.delays_s is None and self.csv_path is None:
            problems.append(ConfigError("delays_s", None, "a trace needs delays_s or csv_path"))
        if self.delays_s is not None:
            if len(self.delays_s) == 0:
                problems.append(ConfigError("delays_s", [], "a trace needs at least one entry"))
            bad = [(i, d) for i, d in enumerate(self.delays_s) if not (math.isnan(d) or (math.isfinite(d) and d >= 0.0))]
            for i, d in bad[:5]:
                problems.append(ConfigError(f"delays_s[{i}]", d, "a delay must be a finite number of seconds >= 0, or NaN for a lost message"))
        if self.csv_path is not None and not self.csv_path.strip():  # Path("") is ".": read as the folder
            problems.append(ConfigError("csv_path", self.csv_path, "must name a CSV file (or leave csv_path out)"))
        if self.csv_path is not None and not self.column:
            problems.append(ConfigError("column", self.column, "must name a CSV column"))
        _raise_all(problems)
        return self

    @classmethod
    def from_measured(cls, delays_s: Sequence[float | None], at_end: TraceEnd = "wrap") -> DelayTrace:
        """A trace from measured per-message delays (None or NaN for a message that was lost)."""
        return cls(delays_s=tuple(math.nan if d is None else float(d) for d in delays_s), at_end=at_end)


class ImpairmentConfig(ValidatedModel):
    """The impairment of one direction of a link (netem's options, per message). Defaults: none.

    Order of the stages for each message, as netem's ``netem_enqueue()``: outage → trace loss →
    duplication → loss → queue limit → (duplicate copy, its own loss / queue / reorder / delay) →
    reordering (send now) or delay (+ rate). See the package docstring for every rule.
    """

    delay_s: float = Field(0.0, description="constant delay (netem `delay`), s")
    jitter_s: float = Field(0.0, description="jitter scale σ (netem `delay D JITTER`), s; see jitter_dist")
    jitter_dist: JitterDistribution = Field(
        "uniform", description="uniform on [delay - σ, delay + σ), or netem's normal / pareto / paretonormal table scaled by σ")
    jitter_correlation_pct: float = Field(0.0, description="lag-1 correlation of successive delays, %")
    loss_pct: float = Field(0.0, description="Bernoulli loss probability (netem `loss random`), %")
    loss_correlation_pct: float = Field(0.0, description="correlation of successive loss draws, %")
    loss_model: LossModel | None = Field(None, description="burst loss model; excludes loss_pct")
    duplicate_pct: float = Field(0.0, description="duplication probability (netem `duplicate`), %")
    duplicate_correlation_pct: float = Field(0.0, description="correlation of successive duplication draws, %")
    reorder_pct: float = Field(0.0, description="probability that an eligible message is sent at once (netem `reorder`), %")
    reorder_correlation_pct: float = Field(0.0, description="correlation of successive reorder draws, %")
    reorder_gap: int = Field(1, description="netem `gap`: messages gap-1 after a send-at-once are always delayed")
    rate: RateLimit | None = Field(None, description="rate limit (netem `rate`); None = unlimited")
    queue_limit: int = Field(1000, description="messages held at once (netem `limit`, default 1000); more are lost (cause queue)")
    outages: tuple[OutageWindow, ...] = Field((), description="windows in which every message sent is lost")
    trace: DelayTrace | None = Field(None, description="per-message delay series replacing delay_s/jitter_s")
    correlation_model: CorrelationModel = Field(
        "rank", description="rank: exact marginals, lag-1 rank correlation ρ; netem: the kernel's get_crandom()")

    @model_validator(mode="after")
    def _check(self) -> ImpairmentConfig:
        problems = [p for p in (_seconds_problem("delay_s", self.delay_s), _seconds_problem("jitter_s", self.jitter_s)) if p]
        problems += _percent_problems(self, (
            "jitter_correlation_pct", "loss_pct", "loss_correlation_pct", "duplicate_pct",
            "duplicate_correlation_pct", "reorder_pct", "reorder_correlation_pct"))
        if self.reorder_gap < 1:
            problems.append(ConfigError("reorder_gap", self.reorder_gap, "must be an integer >= 1 (1 = every message eligible)"))
        if self.queue_limit < 1:
            problems.append(ConfigError("queue_limit", self.queue_limit, "must be an integer >= 1 message"))
        if self.loss_model is not None and self.loss_pct > 0.0:
            problems.append(ConfigError("loss_pct", self.loss_pct, "give either loss_pct (Bernoulli) or loss_model, not both"))
        if self.loss_model is not None and self.loss_correlation_pct > 0.0:
            problems.append(ConfigError("loss_correlation_pct", self.loss_correlation_pct,
                                        "a loss_model carries its own memory; loss correlation applies to loss_pct only"))
        if self.reorder_pct > 0.0 and self.delay_s == 0.0 and self.trace is None:
            problems.append(ConfigError("reorder_pct", self.reorder_pct,
                                        "reordering needs some delay to overtake (delay_s > 0 or a trace), as tc-netem requires"))
        if self.reorder_gap > 1 and self.reorder_pct == 0.0:
            problems.append(ConfigError("reorder_gap", self.reorder_gap, "a reorder gap needs reorder_pct > 0, as tc-netem requires"))
        if self.trace is not None and (self.delay_s > 0.0 or self.jitter_s > 0.0):
            problems.append(ConfigError("trace", "set", f"a trace replaces the delay: delay_s ({self.delay_s}) and "
                                        f"jitter_s ({self.jitter_s}) must be 0"))
        _raise_all(problems)
        return self

    @property
    def is_identity(self) -> bool:
        """True when this configuration changes nothing: every message delivered at once, once."""
        return (self.delay_s == 0.0 and self.jitter_s == 0.0 and self.loss_pct == 0.0 and self.loss_model is None
                and self.duplicate_pct == 0.0 and self.reorder_pct == 0.0 and self.rate is None
                and not self.outages and self.trace is None)


class LinkConfig(ImpairmentConfig):
    """One ``[[links]]`` entry of a scenario: a named impairment on one or both directions.

    ``direction`` = "both" means two independent models, one per direction, each with its own
    seed (``link_seed``). The name keys the link's Zenoh topics (``hil/<rig>/link/<name>/…``).
    """

    name: str = Field("link", pattern=r"^[A-Za-z0-9_\-]+$", description="link name (Zenoh key segment)")
    direction: Direction = Field("both", description="which stream the link impairs: sensors, commands or both")

    def directions(self) -> tuple[Literal["sensors", "commands"], ...]:
        """The directions this link impairs, each getting its own model."""
        return ("sensors", "commands") if self.direction == "both" else (self.direction,)  # type: ignore[return-value]

    def impairment(self) -> ImpairmentConfig:
        """The impairment parameters alone (without name and direction)."""
        return ImpairmentConfig(**self.model_dump(exclude={"name", "direction"}))
