"""The writer's background thread: order, results, errors, bounded memory, stopping."""

from __future__ import annotations

import threading

import pytest

from ratkf_cli.output.writer_thread import WriterThread


def test_calls_run_in_submission_order_and_call_waits_for_them() -> None:
    seen: list[int] = []
    worker = WriterThread()
    for i in range(1000):
        worker.submit(seen.append, i, nbytes=10)
    assert worker.call(len, seen) == 1000
    assert seen == list(range(1000))
    worker.stop()


def test_calls_run_on_the_worker_thread() -> None:
    worker = WriterThread(name="test-writer")
    assert worker.call(lambda: threading.current_thread().name) == "test-writer"
    worker.stop()


def test_the_first_error_is_raised_by_every_later_call_and_the_queue_is_dropped() -> None:
    release = threading.Event()
    seen: list[str] = []
    worker = WriterThread()

    def fail() -> None:
        release.wait(5)
        raise OSError(28, "No space left on device")

    worker.submit(fail, label="image at 5 ns")
    worker.submit(seen.append, "queued behind the failure", label="later image")
    release.set()
    with pytest.raises(OSError, match="No space left"):
        worker.call(seen.append, "after")
    with pytest.raises(OSError, match="No space left"):
        worker.submit(seen.append, "later")
    assert seen == []  # nothing after the failed call ran
    assert isinstance(worker.error, OSError)
    assert worker.error_label == "image at 5 ns"
    worker.stop()


def test_an_error_in_call_is_raised_there_and_kept() -> None:
    worker = WriterThread()
    with pytest.raises(ZeroDivisionError):
        worker.call(lambda: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        worker.submit(print)
    worker.stop()


def test_submit_blocks_while_too_many_bytes_wait() -> None:
    gate = threading.Event()
    worker = WriterThread(max_pending_bytes=100)
    worker.submit(gate.wait, 5, nbytes=150)  # runs, holding its 150 bytes until the gate
    returned = threading.Event()

    def second() -> None:
        worker.submit(len, b"", nbytes=10)
        returned.set()

    t = threading.Thread(target=second)
    t.start()
    assert not returned.wait(0.3)  # 150 > 100 bytes still pending: blocked
    gate.set()
    assert returned.wait(5)
    t.join()
    worker.call(len, b"")
    worker.stop()


def test_stop_drops_queued_calls_and_refuses_new_ones() -> None:
    gate = threading.Event()
    seen: list[int] = []
    worker = WriterThread()
    worker.submit(gate.wait, 5)
    for i in range(10):
        worker.submit(seen.append, i)
    opener = threading.Timer(0.3, gate.set)  # the running call ends after stop() dropped the rest
    opener.start()
    worker.stop()
    opener.join()
    assert seen == []
    with pytest.raises(RuntimeError, match="stopped"):
        worker.submit(seen.append, 1)
    with pytest.raises(RuntimeError, match="stopped"):
        worker.call(len, seen)
    worker.stop()  # again: nothing


def test_bound_must_be_positive() -> None:
    with pytest.raises(ValueError, match="positive"):
        WriterThread(max_pending_bytes=0)


def test_submit_wakes_the_thread_once_wake_bytes_have_come_in() -> None:
    ran = threading.Event()
    worker = WriterThread(wake_bytes=1000)
    worker.submit(ran.set, nbytes=400)
    assert not ran.wait(0.3)  # 400 < 1000 bytes: the thread is not woken for it yet
    worker.submit(len, b"", nbytes=600)  # 1000 bytes since the last wake-up: woken
    assert ran.wait(5)
    later = threading.Event()
    worker.submit(later.set, nbytes=10)
    assert worker.call(later.is_set)  # call() wakes it and runs what was queued first
    worker.stop()


def test_wake_bytes_zero_wakes_at_every_submit_and_must_not_be_negative() -> None:
    ran = threading.Event()
    worker = WriterThread(wake_bytes=0)
    worker.submit(ran.set)
    assert ran.wait(5)
    worker.stop()
    with pytest.raises(ValueError, match="negative"):
        WriterThread(wake_bytes=-1)
