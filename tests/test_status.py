"""The run's status line (coordinator/_status.py): made only when it is shown."""

from __future__ import annotations


def test_a_status_line_is_made_only_when_it_is_shown(monkeypatch, capsys):
    from coordinator._status import Status

    made = []

    def line(text: str):
        return lambda: made.append(text) or text

    off = Status(enabled=False)
    off.update(line("never"))
    off.finish()
    log = Status(enabled=True)
    monkeypatch.setattr(log, "tty", False)
    log.update(line("first"))  # a log: shown at once, then every 5 s
    for i in range(50):
        log.update(line(f"skipped {i}"))
    log.update(line("last"))
    log.finish()  # the newest line, made now
    assert made == ["first", "last"]
    assert capsys.readouterr().err.splitlines() == ["first", "last"]
