"""Walk and sweep progress: a bar on a terminal, plain lines in a log."""

import io

import pytest

from atrias_bringup.progress import NoProgress, PlainProgress, TerminalProgress, progress


class Terminal(io.StringIO):
    def isatty(self):
        return True


def test_a_log_gets_plain_lines_every_tenth_and_at_the_end(monkeypatch):
    monkeypatch.delenv("ATRIAS_PROGRESS", raising=False)
    log = io.StringIO()
    with progress(100, "walk perception", stream=log) as bar:
        assert isinstance(bar, PlainProgress)
        for step in range(1, 96):
            bar.set(step)
    lines = log.getvalue().splitlines()
    assert "\r" not in log.getvalue()
    assert len(lines) == 10, lines  # 10, 20, ... 90, and the last (95) at close
    assert lines[0].startswith("[walk perception] 10/100 step (10 %)") and "ETA" in lines[0]
    assert lines[-1].startswith("[walk perception] 95/100 step (95 %)")


def test_a_terminal_gets_a_bar_and_the_variable_overrides(monkeypatch):
    monkeypatch.delenv("ATRIAS_PROGRESS", raising=False)
    with progress(10, "x", stream=Terminal()) as bar:
        assert isinstance(bar, TerminalProgress)
        bar.set(4)
        assert bar.n == 4
    monkeypatch.setenv("ATRIAS_PROGRESS", "plain")
    assert isinstance(progress(10, "x", stream=Terminal()), PlainProgress)
    monkeypatch.setenv("ATRIAS_PROGRESS", "off")
    assert isinstance(progress(10, "x", stream=Terminal()), NoProgress)
    assert isinstance(progress(10, "x", stream=io.StringIO(), enabled=False), NoProgress)
    monkeypatch.setenv("ATRIAS_PROGRESS", "fancy")
    with pytest.raises(ValueError, match="ATRIAS_PROGRESS"):
        progress(10, "x")
