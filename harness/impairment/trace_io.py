"""Reading delay traces from CSV files: the only I/O of the impairment package.

The format: a header row, then one row per message; the column named by ``DelayTrace.column``
(default ``delay_s``) holds its delay in s, an empty cell or ``nan`` for a message that was lost.
Other columns (seq, times, ...) are ignored, so a per-message table written by an earlier run's
summary can be replayed as it is.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

from controller.errors import ConfigError
from harness.impairment.config import DelayTrace, ImpairmentConfig

_LOST_MARKS = {"", "nan", "NaN", "NAN"}


def read_delay_trace_csv(path: str | Path, column: str = "delay_s") -> tuple[float, ...]:
    """The delays (s) of ``column`` in the CSV file ``path``, NaN for lost messages, in file order.

    Raises ``ConfigError`` naming the file, the row and the value that breaks a rule: the file
    must exist, be UTF-8 text (a leading byte-order mark is skipped) and have a header holding
    ``column``; each row must reach ``column`` and its value be a finite number >= 0 s, empty or
    ``nan``; at least one row.
    """
    p = Path(path)
    if not p.is_file():
        raise ConfigError("trace.csv_path", str(p), "must name an existing CSV file")
    try:
        return _read_delays(p, column)
    except UnicodeDecodeError as exc:
        raise ConfigError("trace.csv_path", str(p), f"must be a UTF-8 text CSV file ({exc.reason}: "
                                                    f"{exc.object[exc.start:exc.end]!r})") from None
    except csv.Error as exc:
        raise ConfigError("trace.csv_path", str(p), f"must be a CSV file ({exc})") from None
    except OSError as exc:
        raise ConfigError("trace.csv_path", str(p), f"cannot be read ({exc.strerror or exc})") from None


def _read_delays(p: Path, column: str) -> tuple[float, ...]:
    out: list[float] = []
    problems: list[ConfigError] = []
    # utf-8-sig: a leading byte-order mark (a spreadsheet's "CSV UTF-8") is no part of the header
    with p.open(newline="", encoding="utf-8-sig") as fh:
        reader = csv.DictReader(fh)
        if reader.fieldnames is None or column not in reader.fieldnames:
            raise ConfigError("trace.column", column, f"must be a column of the header of {p} "
                              f"(found {list(reader.fieldnames or [])})")
        for row in reader:
            line = reader.line_num
            cell = row.get(column)
            if cell is None:  # a short row (DictReader's restval): no cell, not an empty one
                if len(problems) < 5:
                    problems.append(ConfigError(f"{p.name}:{line}.{column}", None,
                                                "the row ends before this column (a lost message is an empty "
                                                "cell or nan, not a missing one)"))
                continue
            raw = cell.strip()
            if raw in _LOST_MARKS:
                out.append(math.nan)
                continue
            try:
                value = float(raw)
            except ValueError:
                value = math.inf
            if not (math.isfinite(value) and value >= 0.0):
                if len(problems) < 5:
                    problems.append(ConfigError(f"{p.name}:{line}.{column}", raw,
                                                "a delay must be a finite number of seconds >= 0, empty or nan"))
                continue
            out.append(value)
    if problems:
        raise ConfigError.collect(problems)
    if not out:
        raise ConfigError("trace.csv_path", str(p), "the trace holds no rows")
    return tuple(out)


def load_trace_files(config: ImpairmentConfig, base_dir: str | Path | None = None) -> ImpairmentConfig:
    """``config`` with its CSV trace read into ``trace.delays_s`` (unchanged without a CSV trace).

    A relative ``csv_path`` is taken relative to ``base_dir`` (the scenario file's folder). The
    path stays in the returned config, so a stored scenario says where its trace came from.
    """
    trace = config.trace
    if trace is None or trace.csv_path is None or trace.delays_s is not None:
        return config
    path = Path(trace.csv_path)
    if not path.is_absolute() and base_dir is not None:
        path = Path(base_dir) / path
    delays = read_delay_trace_csv(path, trace.column)
    loaded = DelayTrace(delays_s=delays, csv_path=trace.csv_path, column=trace.column, at_end=trace.at_end)
    return config.model_copy(update={"trace": loaded})
