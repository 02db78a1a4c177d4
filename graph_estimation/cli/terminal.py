"""What the command writes on stderr: one-line errors, progress with rate and ETA, exit codes.

A progress report is a bar redrawn in place on a terminal, and a line at each quarter to a
file or a pipe (a log of a long job stays short). Either way it says the fraction done,
the time spent, a rate when the caller gives one and the time left (ETA) at that rate::

    ekf on sim/straight [###########...................]  37.0%  21.4x real time  ETA 3 s
    comparing: 50% (1 min 02 s, 1/2 runs, 0.97 runs/min, ETA 1 min 02 s)

A run of several phases (the offline smoother's graph build, optimiser, marginals, CoM
pass) reports each phase on its own, its time counted from its start.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Collection

EXIT_ERROR = 2
"""Exit status of bad input (the package's errors, argparse's)."""
EXIT_INTERRUPTED = 130
"""Exit status of an interrupted run (Ctrl-C), after the library has saved what it had."""

MEASURED_AFTER_S = 0.5
"""No rate nor ETA before this long into a phase [s] (the first reports' would be noise)."""

_bar_open = False
"""A progress bar is on stderr's last line, unfinished (an error then starts a new line)."""

Rate = Callable[[float, float, str], str]
"""``rate(fraction, elapsed_s, phase)``: the rate to show (e.g. ``"12.3x real time"``), or ""."""


def stderr_line(text: str) -> None:
    """Print ``text`` on a line of its own on stderr (after an unfinished progress bar)."""
    global _bar_open
    print(("\n" if _bar_open else "") + text, file=sys.stderr)
    _bar_open = False


def duration_text(seconds: float) -> str:
    """``0.4 s``, ``12 s``, ``2 min 05 s``, ``1 h 03 min``: a duration [s] as a person reads it."""
    if not math.isfinite(seconds):
        return "?"
    if seconds < 9.95:
        return f"{max(seconds, 0.0):.1f} s"
    s = int(round(seconds))
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"


def realtime_rate(duration_s: float) -> Rate:
    """The rate of a pass over a log of ``duration_s``: log seconds per second."""
    def rate(fraction: float, elapsed_s: float, phase: str) -> str:
        return f"{duration_s * fraction / elapsed_s:.1f}x real time" if elapsed_s > 0 else ""

    return rate


def count_rate(total: int, unit: str) -> Rate:
    """The rate of ``total`` jobs (``unit``: their plural name): ``3/8 runs, 2.1 runs/min``."""
    def rate(fraction: float, elapsed_s: float, phase: str) -> str:
        done = int(round(fraction * total))
        per_min = 60.0 * done / elapsed_s if elapsed_s > 0 else math.nan
        speed = f"{per_min:.3g}" if per_min < 100 else f"{per_min:.0f}"  # never 2.7e+03
        return f"{done}/{total} {unit}" + (f", {speed} {unit}/min" if done else "")

    return rate


class ProgressBar:
    """A progress report on stderr (module docstring): call it with the fraction done.

    Args:
        label: what is in progress (``"ekf on sim/straight"``).
        rate: the rate to show, or None for none.
        bounded_phases: phases whose fraction is of a cap the work may stop short of (the
            optimiser's iterations): their ETA is shown as an upper bound, ``ETA ≤ 3 s``.
        clock: the time source [s] (a test's fake).
        terminal: draw a bar (default: whether stderr is a terminal).
    """

    def __init__(self, label: str, rate: Rate | None = None,
                 bounded_phases: Collection[str] = (), clock: Callable[[], float] = time.monotonic,
                 terminal: bool | None = None) -> None:
        self.label = label
        self.rate = rate
        self.bounded_phases = frozenset(bounded_phases)
        self.clock = clock
        self.terminal = sys.stderr.isatty() if terminal is None else terminal
        self._phase: str | None = None
        self._start = clock()
        self._quarter = -1

    def __call__(self, fraction: float, phase: str = "") -> None:
        """Report ``fraction`` (in [0, 1]) of ``phase`` (empty: of the whole job) done."""
        global _bar_open
        fraction = min(max(float(fraction), 0.0), 1.0)
        if phase != self._phase:  # a new phase: its own bar, its own clock
            if _bar_open:  # the last phase's bar stays, as it ended
                print(file=sys.stderr)
                _bar_open = False
            self._phase, self._start, self._quarter = phase, self.clock(), -1
        title = f"{self.label}: {phase}" if phase else self.label
        elapsed = self.clock() - self._start
        facts = self._facts(fraction, elapsed, phase)
        if self.terminal:
            filled = int(30 * fraction)
            end = "\n" if fraction >= 1.0 else ""
            print(f"\r{title} [{'#' * filled}{'.' * (30 - filled)}] {100 * fraction:5.1f}%"
                  + "".join(f"  {f}" for f in facts) + "\033[K", end=end, file=sys.stderr,
                  flush=True)
            _bar_open = fraction < 1.0
            return
        quarter = int(4 * fraction)
        if quarter > self._quarter:
            self._quarter = quarter
            print(f"{title}: {25 * quarter}%" + (f" ({', '.join(facts)})" if facts else ""),
                  file=sys.stderr, flush=True)

    def _facts(self, fraction: float, elapsed_s: float, phase: str) -> list[str]:
        """Time spent, rate and ETA.

        Nothing before :data:`MEASURED_AFTER_S`; at the end the time spent and the rate,
        however short.
        """
        if fraction <= 0.0 or elapsed_s <= 0.0 or (elapsed_s < MEASURED_AFTER_S
                                                   and fraction < 1.0):
            return []
        facts = [duration_text(elapsed_s)]
        rate = self.rate(fraction, elapsed_s, phase) if self.rate is not None else ""
        if rate:
            facts.append(rate)
        if fraction < 1.0:
            left = elapsed_s * (1.0 - fraction) / fraction
            bound = "≤ " if phase in self.bounded_phases else ""
            facts.append(f"ETA {bound}{duration_text(left)}")
        return facts


def say_first_compile(quiet: bool) -> None:
    """On a first run, say why the start is slow (graph_estimation.numerics.jit)."""
    from graph_estimation.numerics.jit import cache_is_cold

    if not quiet and cache_is_cold():
        stderr_line("graph-estimation: first run here: compiling the filters' kernels "
                    "(about half a minute, once; cached in the package's __pycache__)")
