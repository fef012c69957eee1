"""Per-scenario status codes of a batch: a scenario that fails says why, and the batch goes on."""

from __future__ import annotations

import enum


class Status(enum.IntEnum):
    """Why a scenario's numbers are (or are not) to be trusted; ``message`` is what results
    files write."""

    OK = 0
    NONFINITE = 1
    SOLVER = 2

    @property
    def message(self) -> str:
        return _MESSAGES[self]


_MESSAGES = {
    Status.OK: "ok",
    Status.NONFINITE: "non-finite state",
    Status.SOLVER: "solver failed",
}

# Messages by code, for vectorised lookups (``np.asarray(STATUS, object)[codes]``).
STATUS = tuple(_MESSAGES[s] for s in Status)
