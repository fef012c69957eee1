"""A bounded memo shared by a process's threads: what a run asks for again (a causality
search, a model's isolation table, a traced program), least recently used out."""

from __future__ import annotations

import threading
from collections import OrderedDict


class Memo:
    """``get`` / ``put`` by key, at most ``maxsize`` entries (0: keeps nothing); locked, as
    derivations and studies may run in threads (Dask). A stored value is never ``None``."""

    def __init__(self, maxsize: int):
        self.maxsize = maxsize
        self._entries: OrderedDict = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key):
        """The value kept for ``key``, else ``None``."""
        with self._lock:
            value = self._entries.get(key)
            if value is not None:
                self._entries.move_to_end(key)
            return value

    def put(self, key, value) -> None:
        with self._lock:
            self._entries[key] = value
            self._entries.move_to_end(key)
            while len(self._entries) > self.maxsize:
                self._entries.popitem(last=False)

    def pop(self, key) -> None:
        with self._lock:
            self._entries.pop(key, None)

    def clear(self) -> None:
        with self._lock:
            self._entries.clear()

    def __len__(self) -> int:
        return len(self._entries)


__all__ = ["Memo"]
