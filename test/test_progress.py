"""progress.Progress: a bar on a terminal, plain lines (one per tenth, and the end) in a log."""
import io
from pathlib import Path

import pytest

from orthocal_ros import cli
from orthocal_ros.progress import Progress
from orthocal_ros.records import offline


class Terminal(io.StringIO):
    def isatty(self):
        return True


def test_a_log_gets_one_plain_line_per_tenth_and_no_carriage_return():
    log = io.StringIO()
    with Progress(1000, "reading", stream=log) as p:
        for _ in range(1000):
            p.update()
    lines = log.getvalue().splitlines()
    assert "\r" not in log.getvalue() and len(lines) == 11
    assert lines[0].startswith("reading: 1/1000 (0 %)")
    assert lines[-1].startswith("reading: 1000/1000 (100 %)")


def test_a_step_stopped_early_says_where_it_stopped():
    log = io.StringIO()
    with Progress(100, "x", stream=log) as p:
        p.update(55)
    assert log.getvalue().splitlines()[-1].startswith("x: 55/100 (55 %)")


def test_a_terminal_gets_a_bar_redrawn_in_place():
    tty = Terminal()
    with Progress(4, "bar", stream=tty) as p:
        p.callback(4, 4)
    out = tty.getvalue()
    assert out.startswith("\rbar") and "[" + "#" * 30 + "] 4/4" in out and out.endswith("\n")


def test_disabled_is_silent():
    log = Terminal()
    with Progress(10, "quiet", stream=log, enabled=False) as p:
        p.update(10)
    assert log.getvalue() == ""


# --------------------------------------------- the long commands: identify --bag, recover
SAMPLE = Path(__file__).resolve().parents[1] / "bags" / "sample"


@pytest.mark.parametrize("large", [False, True])
def test_identify_bag_shows_the_reading_of_a_large_bag(monkeypatch, capsys, large):
    if large:                                   # the sample's 682 messages count as large
        monkeypatch.setattr(offline, "LARGE_BAG", 600)
    assert cli.main(["identify", "--bag", str(SAMPLE)]) == 0
    err = capsys.readouterr().err.splitlines()
    said = [line for line in err if line.startswith("reading sample: ")]
    assert len(said) == (11 if large else 0)
    assert not large or said[-1].startswith("reading sample: 682/682 (100 %)")


def test_recover_shows_the_reading_and_writing_of_a_large_bag(monkeypatch, capsys, tmp_path):
    monkeypatch.setattr(offline, "LARGE_BAG", 600)
    assert cli.main(["recover", str(SAMPLE), "--out", str(tmp_path / "copy")]) == 0
    out = capsys.readouterr()
    said = [line for line in out.err.splitlines() if line.startswith("recover: ")]
    assert len(said) == 11 and said[-1].startswith("recover: 1364/1364 (100 %)")
    assert "recovered 682 messages" in out.out
