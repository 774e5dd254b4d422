"""threads.run_threaded: every item once, on the pool's threads, and nested calls finish."""

import threading

import pytest

from drake_riskview.threads import run_threaded, thread_count


def test_thread_count_is_clamped_to_the_items_and_at_least_one():
    assert thread_count(4, 2) == 2 and thread_count(3, 10) == 3 and thread_count(5, 0) == 1
    assert 1 <= thread_count(0, 100) <= 100  # one per CPU


@pytest.mark.parametrize("workers", [1, 2, 4])
def test_every_item_runs_once(workers):
    seen, lock = [], threading.Lock()

    def work(i):
        with lock:
            seen.append(i)

    run_threaded(work, list(range(37)), workers)
    assert sorted(seen) == list(range(37))


def test_threaded_work_inside_threaded_work_finishes():
    """Each outer item runs threaded inner work: with every pool thread busy on an outer item,
    waiting for the pool again would deadlock; the inner items run on the calling thread."""
    done, lock = [], threading.Lock()

    def inner(item):
        with lock:
            done.append(item)

    def outer(i):
        run_threaded(inner, [(i, j) for j in range(5)], 2)

    t = threading.Thread(target=run_threaded, args=(outer, list(range(4)), 2), daemon=True)
    t.start()
    t.join(timeout=30)
    assert not t.is_alive(), "nested run_threaded deadlocked"
    assert sorted(done) == [(i, j) for i in range(4) for j in range(5)]
