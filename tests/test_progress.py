import io
import re
import time

from deftransfer.progress import Progress


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_off_a_terminal_is_plain_lines_with_rate_and_time_left():
    log = io.StringIO()
    progress = Progress(False, stream=log, delay=0.0, interval=0.0)
    with progress.bar(4, "correspondence") as bar:
        for _ in range(4):
            time.sleep(0.01)
            bar.update()
    with progress.step("factorising"):
        pass
    text = log.getvalue()
    assert "\r" not in text and "\x1b" not in text
    lines = text.splitlines()
    assert len(lines) == 5, text
    assert re.fullmatch(r"correspondence: 1/4 steps, [\d.]+ steps/s, about [\d.]+ s left",
                        lines[0]), lines[0]
    assert re.fullmatch(r"correspondence: 4/4 steps, [\d.]+ steps/s, done in [\d.]+ s",
                        lines[3]), lines[3]
    assert re.fullmatch(r"factorising: done in [\d.]+ s", lines[4]), lines[4]


def test_progress_off_a_terminal_is_silent_for_short_steps_and_throttled():
    log = io.StringIO()
    progress = Progress(False, stream=log, delay=60.0)
    with progress.bar(3, "poses") as bar, progress.step("factorising"):
        bar.update(3)
    assert log.getvalue() == ""
    progress = Progress(False, stream=log, delay=0.0, interval=3600.0)
    with progress.bar(100, "poses", unit="pose") as bar:
        for _ in range(100):
            bar.update()
    lines = log.getvalue().splitlines()  # the first update, then the last
    assert [line.split(",")[0] for line in lines] == ["poses: 1/100 poses", "poses: 100/100 poses"]


def test_progress_on_a_terminal_is_a_bar_with_rate_and_time_left():
    tty = Terminal()
    progress = Progress(False, stream=tty, delay=0.0)
    with progress.bar(3, "correspondence") as bar:
        for _ in range(3):
            time.sleep(0.15)  # past tqdm's redraw interval
            bar.update()
    text = tty.getvalue()
    assert "\r" in text and "2/3" in text
    assert re.search(r"00:00 elapsed, 00:00 left,\s+[\d.]+ ?(step/s|s/step)", text), text
    tty = Terminal()
    with Progress(False, stream=tty, delay=0.0).step("factorising"):
        time.sleep(0.7)
    assert "factorising: 00:00 elapsed" in tty.getvalue()


def test_quiet_progress_writes_nothing():
    log = Terminal()
    progress = Progress(True, stream=log, delay=0.0)
    with progress.bar(2, "x") as bar, progress.step("y"):
        bar.update(2)
    assert log.getvalue() == ""
