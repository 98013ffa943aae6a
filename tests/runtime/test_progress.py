"""JobProgress off a terminal: a line at most every 10 s while work advances, a unit's own line, a closing line."""

from __future__ import annotations

import io

from ldvrl_runtime.progress import JobProgress


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_off_a_terminal_it_prints_a_line_every_ten_seconds_and_at_the_end():
    out, clock = io.StringIO(), Clock()
    bar = JobProgress("dataset detect", 6000, "frames", stream=out, clock=clock)
    assert bar.tty is False  # a StringIO is no terminal
    for _ in range(3):  # 3 frames in 9 s: nothing yet
        clock.t += 3.0
        bar.update(1)
    assert out.getvalue() == ""
    clock.t += 3.0
    bar.update(1)  # 12 s since the start
    bar.set_postfix(epoch=2, loss="0.125")
    clock.t += 9.0
    bar.update(1)  # 9 s since the last line: still quiet
    bar.note("[1/2] cell done")
    clock.t += 10.0
    bar.update(5995)
    bar.close()
    bar.close()  # closing twice prints once
    assert out.getvalue().splitlines() == [
        "dataset detect: 4/6,000 frames (0%), 12 s",
        "[1/2] cell done",
        "dataset detect: 6,000/6,000 frames (100%), 31 s, epoch 2, loss 0.125",
        "dataset detect: 6,000/6,000 frames (100%), 31 s, epoch 2, loss 0.125 - done",
    ]


def test_a_stopped_job_closes_without_done_and_a_resumed_one_counts_from_initial():
    out = io.StringIO()
    bar = JobProgress("train-detector rgb", 10, "batches", stream=out, clock=Clock(), initial=4)
    bar.update(2)
    bar.close()
    assert out.getvalue() == "train-detector rgb: 6/10 batches (60%), 0 s\n"


def test_on_a_terminal_it_draws_a_bar_and_prints_notes_above_it():
    out = io.StringIO()
    bar = JobProgress("suite smoke", 4, "episodes", stream=out, tty=True)
    bar.update(4)
    bar.note("[1/1] servo / as-trained: success 1.00")
    bar.close()
    text = out.getvalue()
    assert "[1/1] servo / as-trained: success 1.00" in text and "4/4" in text and "suite smoke" in text

