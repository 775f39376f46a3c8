"""Progress of a long loop on stderr, also where stderr is not a terminal (a log file, CI, a pipe).

On a terminal: a tqdm bar. Elsewhere: whole lines, one every `fraction` of the loop or every
`interval_s` seconds, whichever comes first, once the loop has run `delay_s` (a loop shorter than that
prints nothing), and a closing line with the time taken. tqdm itself writes carriage returns, not
lines, to a file, which a log shows as one growing line or nothing until the end.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import TextIO

from safefilters.interface import check_number

__all__ = ["ProgressConfig", "PROGRESS", "progress_steps"]


@dataclass(frozen=True)
class ProgressConfig:
    """When a non-terminal stream gets a line: every `fraction` of the steps or `interval_s` seconds
    (whichever first), after the first `delay_s` seconds."""

    fraction: float = 0.1
    interval_s: float = 10.0
    delay_s: float = 3.0

    def __post_init__(self):
        check_number("fraction", self.fraction, 0.0, strict_low=True, high=1.0)
        check_number("interval_s", self.interval_s, 0.0, strict_low=True)
        check_number("delay_s", self.delay_s, 0.0)


PROGRESS = ProgressConfig()  # the one setting every command uses (a test may replace it)


def progress_steps(
    total: int, desc: str, show: bool | None = None, stream: TextIO | None = None, clock=time.monotonic
) -> Iterator[int]:
    """range(total), reporting its progress on `stream` (default stderr): show=None reports (a bar on
    a terminal, lines elsewhere), True forces the bar, False is silent. Stopping early (a `break`)
    closes it with the steps done."""
    stream = sys.stderr if stream is None else stream
    tty = bool(getattr(stream, "isatty", lambda: False)())
    if show is False:
        yield from range(total)
    elif show or tty:
        from tqdm import tqdm

        yield from tqdm(range(total), desc=desc, file=stream, leave=False)
    else:
        yield from _lines(total, desc, stream, PROGRESS, clock)


def _lines(total: int, desc: str, stream: TextIO, cfg: ProgressConfig, clock) -> Iterator[int]:
    every = max(1, math.ceil(cfg.fraction * total))  # steps between the lines of fractions
    start = last = clock()
    next_step, ran, printed = every, 0, False
    try:
        for k in range(total):  # k steps are done when step k starts
            now = clock()
            if k and now - start >= cfg.delay_s and (k >= next_step or now - last >= cfg.interval_s):
                print(f"{desc}: {k}/{total} steps ({100 * k / total:.0f}%), {now - start:.0f} s", file=stream)
                stream.flush()
                printed, last = True, now
                next_step = (k // every + 1) * every
            ran = k + 1
            yield k
    finally:
        if printed:
            print(f"{desc}: done, {ran}/{total} steps in {clock() - start:.0f} s", file=stream, flush=True)
