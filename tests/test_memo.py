"""The bounded memo a process's threads share (jfdi._memo): least recently used out, a read
refreshing its entry, nothing kept at size 0, and threads reading and writing at once.

Reference: the contents expected after each operation, worked out by hand."""

from __future__ import annotations

import threading

from jfdi._memo import Memo


def test_least_recently_used_goes_first():
    m = Memo(2)
    m.put("a", 1)
    m.put("b", 2)
    assert m.get("a") == 1  # a is now the most recent
    m.put("c", 3)
    assert (m.get("a"), m.get("b"), m.get("c")) == (1, None, 3)
    m.put("a", 4)  # a written again: the newest, c the oldest
    m.put("d", 5)
    assert (m.get("a"), m.get("c"), m.get("d"), len(m)) == (4, None, 5, 2)
    m.pop("a")
    m.pop("missing")
    assert len(m) == 1
    m.clear()
    assert len(m) == 0 and m.get("d") is None


def test_size_zero_keeps_nothing():
    m = Memo(0)
    m.put("a", 1)
    assert m.get("a") is None and len(m) == 0


def test_threads_share_it():
    m = Memo(64)
    errors = []

    def work(k):
        try:
            for i in range(2000):
                m.put((k, i % 100), i)
                m.get((k, (i * 7) % 100))
        except Exception as e:  # noqa: BLE001
            errors.append(e)

    threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors and len(m) == 64
