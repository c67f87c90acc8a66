"""misc.run.progress.Progress with a fake clock: plain log lines (non-tty) and the in-place
terminal line (tty)."""
import io

import pytest

from misc.run.progress import Progress, format_duration


class FakeClock:
    def __init__(self, t=1000.0):
        self.t = t

    def __call__(self):
        return self.t

    def advance(self, dt):
        self.t += dt


class TTY(io.StringIO):
    def isatty(self):
        return True


def _plain(total=4_000_000, initial=0, interval_s=30.0, **kw):
    clock, out = FakeClock(), io.StringIO()
    return Progress(total, initial=initial, stream=out, interval_s=interval_s, clock=clock,
                    **kw), clock, out


def _tty(total=1000, initial=0, **kw):
    clock, out = FakeClock(), TTY()
    return Progress(total, initial=initial, stream=out, clock=clock, **kw), clock, out


def test_format_duration():
    assert format_duration(0) == "0:00:00"
    assert format_duration(1662) == "0:27:42"
    assert format_duration(3 * 3600 + 5 * 60 + 9.4) == "3:05:09"
    assert format_duration(125 * 3600) == "125:00:00"
    assert format_duration(None) == format_duration(float("inf")) == format_duration(-1) == "?"


def test_plain_line_contents_rate_and_eta():
    p, clock, out = _plain(label="sac push")
    for i in range(1, 71):      # 70 s at 2,310 steps/s
        clock.advance(1.0)
        p.update(2310 * i, eval_success=0.05)
    lines = out.getvalue().splitlines()
    assert len(lines) == 2      # at 30 s and 60 s
    step = 2310 * 60
    left_s = (4_000_000 - step) / 2310
    assert lines[1] == (f"sac push  step {step}/4000000 (3.5%)  2,310 steps/s  "
                        f"eval success 0.050  ETA {format_duration(left_s)}")
    assert p.rate == pytest.approx(2310)
    assert p.eta_s == pytest.approx((4_000_000 - 2310 * 70) / 2310)


def test_plain_lines_are_throttled_to_interval():
    p, clock, out = _plain(total=10_000, interval_s=30.0)
    for i in range(1, 1001):    # 100 s in 0.1 s ticks
        clock.advance(0.1)
        p.update(i)
    assert len(out.getvalue().splitlines()) == 3     # at 30, 60 and 90 s
    p2, clock2, out2 = _plain(total=100, interval_s=0)
    for i in range(1, 6):
        clock2.advance(1)
        p2.update(i)
    assert len(out2.getvalue().splitlines()) == 5    # interval 0: every update


def test_rate_uses_recent_window_not_since_start():
    # resumed at 1,000,000 steps, then a slow 60 s warm-up (10 steps/s), then 1,000 steps/s
    p, clock, out = _plain(total=2_000_000, initial=1_000_000, window_s=60.0)
    step = 1_000_000
    for _ in range(60):
        clock.advance(1.0)
        step += 10
        p.update(step)
    assert p.rate == pytest.approx(10.0)   # the resumed-from steps are not counted
    for _ in range(120):
        clock.advance(1.0)
        step += 1000
        p.update(step)
    assert p.rate == pytest.approx(1000.0, rel=0.02)  # the warm-up has left the window
    assert p.eta_s == pytest.approx((2_000_000 - step) / 1000.0, rel=0.02)


def test_rate_and_eta_unknown_before_time_passes():
    p, clock, out = _plain(total=100)
    p.update(10)
    assert p.rate is None and p.eta_s is None
    assert "? steps/s" in p.format_line() and p.format_line().endswith("ETA ?")
    clock.advance(2.0)
    p.update(20)
    assert p.rate == pytest.approx(10.0) and p.eta_s == pytest.approx(8.0)


def test_step_beyond_total_and_going_back():
    p, clock, out = _plain(total=100)
    clock.advance(1)
    p.update(130)              # SB3 may overshoot total_timesteps
    assert "(100.0%)" in p.format_line() and p.eta_s == 0.0
    clock.advance(1)
    p.update(50)               # went back: the rate window restarts
    assert p.rate is None
    clock.advance(1)
    p.update(60)
    assert p.rate == pytest.approx(10.0)


def test_note_and_close_plain():
    p, clock, out = _plain(total=1000, label="run")
    clock.advance(5)
    p.update(500, eval=0.25)
    p.note("eval at 500: success 0.250\n")
    clock.advance(5)
    p.update(1000)
    p.close()
    p.close()                  # idempotent
    lines = out.getvalue().splitlines()
    assert lines == ["eval at 500: success 0.250",
                     "run  step 1000/1000 (100.0%)  100 steps/s  eval 0.250  done in 0:00:10"]
    with pytest.raises(RuntimeError, match="closed"):
        p.update(1000)


def test_fields_are_kept_until_changed_or_removed():
    p, clock, out = _plain(total=100)
    p.update(1, eval=0.5, episodes=1200, name="x")
    assert "eval 0.500  episodes 1,200  name x" in p.format_line()
    p.update(2, eval=None)
    assert "eval" not in p.format_line() and "episodes 1,200" in p.format_line()


def test_tty_redraws_in_place_and_throttles():
    p, clock, out = _tty(total=1000, label="ppo")
    p.update(1)                                   # first update always draws
    assert out.getvalue().startswith("\rppo    0.1% |")
    n = out.getvalue().count("\r")
    for i in range(2, 102):                       # 100 updates over 1 s: ~10 redraws
        clock.advance(0.01)
        p.update(i)
    redraws = out.getvalue().count("\r") - n
    assert 9 <= redraws <= 11
    assert "\n" not in out.getvalue()             # one line, redrawn
    last = out.getvalue().rsplit("\r", 1)[1]
    assert last.startswith("ppo   10.0% |##   ")   # the last redraw was at step 100


def test_tty_line_contents():
    p, clock, out = _tty(total=10_000, label="ppo")
    clock.advance(4.0)
    p.update(1000, eval_success=0.05)
    assert out.getvalue() == ("\rppo   10.0% |##                  | 1,000/10,000  250 steps/s"
                              "  ETA 0:00:36  eval success 0.050")
    clock.advance(4.0)
    p.update(1030)
    assert out.getvalue().rsplit("\r", 1)[1].startswith("ppo   10.3% |##   ")
    assert "  129 steps/s  ETA 0:01:10  eval success 0.050" in out.getvalue()


def test_tty_reaching_total_is_drawn_at_once_and_close_ends_line():
    p, clock, out = _tty(total=100)
    p.update(10)
    clock.advance(0.01)
    p.update(100)                                 # inside the throttle window, but final
    assert out.getvalue().rsplit("\r", 1)[1].startswith("100.0% |" + "#" * 20 + "|")
    p.close()
    assert out.getvalue().endswith("\n")
    assert "done in 0:00:00" in out.getvalue().rsplit("\r", 1)[1]


def test_tty_note_clears_bar_and_redraws_it_below():
    p, clock, out = _tty(total=1000)
    clock.advance(1)
    p.update(400, eval=0.1)
    bar = out.getvalue()
    p.note("eval at 400: success 0.100")
    after = out.getvalue()[len(bar):]
    # clear the bar, the note on a line of its own, then the bar again
    assert after.startswith("\r" + " " * len(bar.lstrip("\r")) + "\reval at 400: success 0.100\n\r")
    assert "400/1,000" in after.rsplit("\n", 1)[1] and "eval 0.100" in after


def test_tty_shorter_line_blanks_leftovers(monkeypatch):
    p, clock, out = _tty(total=1000)
    p.update(1, comment="a long field value here")
    long_len = len(out.getvalue()) - 1
    clock.advance(1)
    p.update(2, comment=None)
    last = out.getvalue().rsplit("\r", 1)[1]
    assert len(last) == long_len and last.endswith(" ")


def test_tty_line_fits_terminal_width(monkeypatch):
    monkeypatch.setenv("COLUMNS", "40")
    p, clock, out = _tty(total=1000)
    p.update(1, note="x" * 100)
    assert len(out.getvalue().lstrip("\r")) == 39


def test_bad_arguments():
    with pytest.raises(ValueError, match="total"):
        Progress(0)
    with pytest.raises(ValueError, match="initial"):
        Progress(10, initial=11)
    with pytest.raises(ValueError, match="interval_s"):
        Progress(10, interval_s=-1)
    with pytest.raises(ValueError, match="window_s"):
        Progress(10, window_s=0)


def test_context_manager_closes_and_default_stream_is_stderr(capsys):
    with Progress(10, interval_s=1e9) as p:
        p.update(10)
    assert p.closed
    err = capsys.readouterr().err
    assert err.startswith("step 10/10 (100.0%)") and "done in" in err
