"""A progress reporter for long training loops that reads well on a terminal and in logs.

    progress = Progress(total=4_000_000, initial=resumed_steps, label="sac push")
    for ...:
        progress.update(step)                         # cheap; call as often as you like
        if evaluated:
            progress.update(step, eval_success=0.05)  # fields stay until changed
            progress.note(f"eval at {step}: success 0.050")
    progress.close()

A trainer shows an eval.csv row with ``progress.show_eval(step, row, goal_blind=...)``:
its success, or for a run whose policy never sees the goal (zero_goals) the MI reward
per step and the object's path per episode beside a random policy's, with a note once
that such a run's success stays near zero (:func:`eval_fields`).

On a terminal (``stream.isatty()``) it redraws one line in place with ``\\r``, at most
about 10 times a second::

    sac push   4.0% |#                   | 160,000/4,000,000  2,310 steps/s  ETA 0:27:42  eval success 0.050

Anywhere else (CI, nohup, a log file) it prints a plain line at most every ``interval_s``
seconds, and a last one at :meth:`Progress.close`::

    sac push  step 160000/4000000 (4.0%)  2,310 steps/s  eval success 0.050  ETA 0:27:42

The rate is measured over the last ``window_s`` seconds rather than since the start, so
neither the steps a resumed run starts from nor a slow warm-up distort it or the ETA.
``unit`` names what is counted when it is not environment steps (``unit="episodes"``:
``episodes 3/200 ... 2.1 episodes/s``). Used as a context manager, an exception ends the
line without the final ``done in`` summary (:meth:`Progress.abort`).
"""
from __future__ import annotations

import math
import shutil
import sys
import time
from collections import deque
from typing import Callable, Optional, TextIO

__all__ = ["Progress", "format_duration", "eval_fields", "GOAL_BLIND_NOTE"]

_BAR_WIDTH = 20
_SAMPLES_PER_WINDOW = 20      # rate samples kept per window (bounds memory and cost)


def format_duration(seconds: Optional[float]) -> str:
    """``seconds`` as ``h:mm:ss`` (``"?"`` when unknown, negative or infinite)."""
    if seconds is None or not math.isfinite(seconds) or seconds < 0:
        return "?"
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def _format_rate(rate: Optional[float], unit: str = "steps") -> str:
    if rate is None:
        return f"? {unit}/s"
    if rate >= 100:
        return f"{rate:,.0f} {unit}/s"
    return f"{rate:.1f} {unit}/s"


#: said once, at the first evaluation, by the progress of a run whose policy never sees
#: the goal (zero_goals: reward misc's default)
GOAL_BLIND_NOTE = ("note: the policy of this run never sees the goal (zero_goals, the default "
                   "of reward misc), so its success stays near zero; what it learns shows in "
                   "the MI reward per step and the object's path per episode, beside a "
                   "random policy's")


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def eval_fields(row: dict, goal_blind: bool = False) -> dict:
    """The progress fields of an evaluation row (eval.csv's columns): ``success``; for a
    goal-blind run (``goal_blind``: zero_goals) instead the MI reward per step
    (``mi_reward_mean``) and the object's path per episode (``object_motion``), each
    with a random policy's (``random_*``) where the row has it. Missing or NaN figures
    are left out (sb3 runs record no random baseline, PlayGround no object). A row with
    the fresh protocol's success (``fresh_success``) shows it as ``fresh``."""
    if not goal_blind:
        fields = {"success": row.get("success_rate")}
        if _finite(row.get("fresh_success")):
            fields["fresh"] = row["fresh_success"]
        return fields
    fields = {}
    for column, name, fmt in (("mi_reward_mean", "MI_reward", "{:.3f}"),
                              ("object_motion", "object_path", "{:.3f} m")):
        value, random = row.get(column), row.get("random_" + column)
        if _finite(value):
            text = fmt.format(value)
            if _finite(random):
                text += f" (random {fmt.format(random)})"
            fields[name] = text
    return fields or {"success": row.get("success_rate")}


def _format_value(v) -> str:
    if isinstance(v, bool) or v is None:
        return str(v)
    if isinstance(v, int):
        return f"{v:,}"
    if isinstance(v, float):
        if not math.isfinite(v):
            return str(v)
        return f"{v:,.0f}" if abs(v) >= 1000 else f"{v:.3f}"
    return str(v)


class Progress:
    """Progress of a loop of ``total`` steps, starting at step ``initial``.

    ``stream``: where to write (default ``sys.stderr`` at construction time).
    ``interval_s``: the least time between two plain log lines when ``stream`` is not a
    terminal (0: a line at every :meth:`update`). ``label``: printed at the start of
    each line. ``window_s``: the span of the recent window the rate (and so the ETA) is
    measured over. ``min_redraw_s``: the least time between two redraws on a terminal.
    ``clock``: a function returning seconds (injectable for tests). ``unit``: what the
    steps count (``steps``, ``episodes``, ``updates`` ...), for the rate and the log line.
    """

    def __init__(self, total: int, initial: int = 0, stream: Optional[TextIO] = None,
                 interval_s: float = 30.0, label: str = "", *,
                 clock: Callable[[], float] = time.monotonic, window_s: float = 60.0,
                 min_redraw_s: float = 0.1, unit: str = "steps"):
        if isinstance(total, bool) or not isinstance(total, int) or total < 1:
            raise ValueError(f"total must be a positive int, got {total!r}")
        if isinstance(initial, bool) or not isinstance(initial, int) or not 0 <= initial <= total:
            raise ValueError(f"initial must be an int in [0, total={total}], got {initial!r}")
        for name, v in (("interval_s", interval_s), ("min_redraw_s", min_redraw_s)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        if not (isinstance(window_s, (int, float)) and math.isfinite(window_s) and window_s > 0):
            raise ValueError(f"window_s must be a finite number > 0, got {window_s!r}")
        self.total = total
        self.initial = initial
        self.stream = stream if stream is not None else sys.stderr
        self.interval_s = float(interval_s)
        self.label = str(label)
        self.unit = str(unit) or "steps"
        self.window_s = float(window_s)
        self.min_redraw_s = float(min_redraw_s)
        self.clock = clock
        self.tty = _isatty(self.stream)
        self.fields: dict = {}
        self.closed = False
        now = clock()
        self._start = now
        self.step = initial
        self._now = now
        self._samples = deque([(now, initial)])   # (time, step), oldest first
        self._last_out = now                      # last plain line / redraw
        self._drawn_len = 0                       # length of the line on screen (tty)
        self._drawn_step = initial                # the step that line shows
        self._goal_blind_noted = False

    # ---------------------------------------------------------------- measurements
    @property
    def rate(self) -> Optional[float]:
        """Steps per second over the recent window; None until time has passed."""
        t0, s0 = self._samples[0]
        dt = self._now - t0
        if dt <= 0:
            return None
        return max(self.step - s0, 0) / dt

    @property
    def eta_s(self) -> Optional[float]:
        """Seconds left at the current rate (0 once ``total`` is reached), or None."""
        left = self.total - self.step
        if left <= 0:
            return 0.0
        rate = self.rate
        return left / rate if rate else None

    @property
    def elapsed_s(self) -> float:
        return self._now - self._start

    def _record(self, step: int) -> None:
        now = self.clock()
        if step < self.step:                        # went back (e.g. a reload): restart the window
            self._samples.clear()
            self._samples.append((now, step))
        elif now - self._samples[-1][0] >= self.window_s / _SAMPLES_PER_WINDOW:
            self._samples.append((now, step))
        # keep the newest sample at or before the window's start as the reference point
        while len(self._samples) >= 2 and self._samples[1][0] <= now - self.window_s:
            self._samples.popleft()
        self._now = now
        self.step = step

    # ---------------------------------------------------------------- lines
    def _fields_text(self) -> str:
        return "  ".join(f"{k.replace('_', ' ')} {_format_value(v)}"
                         for k, v in self.fields.items())

    def _pct(self) -> float:
        return min(100.0 * self.step / self.total, 100.0)

    def format_line(self, final: bool = False) -> str:
        """The plain log line (what a non-terminal stream gets)."""
        parts = [self.label] if self.label else []
        noun = "step" if self.unit == "steps" else self.unit
        parts.append(f"{noun} {self.step}/{self.total} ({self._pct():.1f}%)")
        parts.append(_format_rate(self.rate, self.unit))
        if self.fields:
            parts.append(self._fields_text())
        parts.append(f"done in {format_duration(self.elapsed_s)}" if final
                     else f"ETA {format_duration(self.eta_s)}")
        return "  ".join(parts)

    def format_bar(self, final: bool = False) -> str:
        """The terminal line (without ``\\r``)."""
        filled = int(_BAR_WIDTH * self._pct() / 100.0)
        parts = [self.label] if self.label else []
        parts.append(f"{self._pct():5.1f}% |{'#' * filled}{' ' * (_BAR_WIDTH - filled)}| "
                     f"{self.step:,}/{self.total:,}")
        parts.append(_format_rate(self.rate, self.unit))
        parts.append(f"done in {format_duration(self.elapsed_s)}" if final
                     else f"ETA {format_duration(self.eta_s)}")
        if self.fields:
            parts.append(self._fields_text())
        return "  ".join(parts)

    def _write(self, text: str) -> None:
        self.stream.write(text)
        self.stream.flush()

    def _draw(self, final: bool = False) -> None:
        cols = shutil.get_terminal_size(fallback=(120, 24)).columns
        line = self.format_bar(final=final)[: max(cols - 1, 10)]
        pad = " " * max(self._drawn_len - len(line), 0)   # blank what a longer line left
        self._write("\r" + line + pad)
        self._drawn_len = len(line)
        self._drawn_step = self.step
        self._last_out = self._now

    def _clear(self) -> None:
        if self._drawn_len:
            self._write("\r" + " " * self._drawn_len + "\r")
            self._drawn_len = 0

    # ---------------------------------------------------------------- API
    def update(self, step: int, **fields) -> None:
        """Record that the loop is at ``step`` (absolute, not an increment). ``fields``
        (e.g. ``eval_success=0.05``, shown as ``eval success 0.050``) are kept and shown
        until they are given again; a field set to None is removed."""
        if self.closed:
            raise RuntimeError("update() on a closed Progress")
        for k, v in fields.items():
            if v is None:
                self.fields.pop(k, None)
            else:
                self.fields[k] = v
        self._record(int(step))
        if self.tty:
            if (self._now - self._last_out >= self.min_redraw_s or not self._drawn_len
                    or (self.step >= self.total > self._drawn_step)):
                self._draw()
        elif self._now - self._last_out >= self.interval_s:
            self._write(self.format_line() + "\n")
            self._last_out = self._now

    def show_eval(self, step: int, row: dict, goal_blind: bool = False) -> None:
        """Show an evaluation ``row`` (eval.csv's columns) from now on: its
        :func:`eval_fields`; a goal-blind run also says :data:`GOAL_BLIND_NOTE` once, at
        its first evaluation, so that a success of zero is not read as a failure."""
        if goal_blind and not self._goal_blind_noted:
            self._goal_blind_noted = True
            self.note(GOAL_BLIND_NOTE)
        self.update(step, **eval_fields(row, goal_blind))

    def note(self, text: str) -> None:
        """Print ``text`` as a line of its own now (e.g. an evaluation result); on a
        terminal the progress line is cleared first and redrawn under it."""
        text = str(text).rstrip("\n")
        if self.tty and self._drawn_len and not self.closed:
            self._clear()
            self._write(text + "\n")
            self._draw()
        else:
            self._write(text + "\n")

    def close(self) -> None:
        """Print the final line (``done in h:mm:ss`` instead of the ETA). Idempotent."""
        if self.closed:
            return
        self.closed = True
        self._record(self.step)
        if self.tty:
            self._draw(final=True)
            self._write("\n")
            self._drawn_len = 0
        else:
            self._write(self.format_line(final=True) + "\n")

    def abort(self) -> None:
        """Stop without the final summary (the loop failed): on a terminal the progress
        line is ended so that what comes next (an error) starts on a line of its own.
        Idempotent; a closed Progress stays as it is."""
        if self.closed:
            return
        self.closed = True
        if self.tty and self._drawn_len:
            self._write("\n")
            self._drawn_len = 0

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def _isatty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):
        return False
