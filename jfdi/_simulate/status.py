"""Per-scenario status codes of a batch: a scenario that fails says why, and the batch goes on."""

from __future__ import annotations

import enum

from .._registry import CHECKS


class Status(enum.IntEnum):
    """Why a scenario's numbers are (or are not) to be trusted; ``message`` is what results
    files write. Every code but ``OK`` is a failed scenario: its numbers are left out of the
    statistics (and, for the non-finite codes, written as NaN)."""

    OK = 0
    NONFINITE = 1  # the plant's states
    SOLVER = 2
    NONFINITE_MEASUREMENT = 3  # a measured state (finite plant, overflowing noise)
    NONFINITE_ENERGY = 4  # R_d, its score max|R_d| or the supplied energy
    NONFINITE_RESIDUAL = 5  # an state residual r_i

    @property
    def message(self) -> str:
        return _MESSAGES[self]


_MESSAGES = {
    Status.OK: "ok",
    Status.NONFINITE: "non-finite state",
    Status.SOLVER: "solver failed",
    Status.NONFINITE_MEASUREMENT: "non-finite measurement",
    Status.NONFINITE_ENERGY: "non-finite energy residual",
    Status.NONFINITE_RESIDUAL: "non-finite isolation residual",
}

# Messages by code, for vectorised lookups (``np.asarray(STATUS, object)[codes]``).
STATUS = tuple(_MESSAGES[s] for s in Status)


# The status of each kind of a residual family's checks (``AbstractResidual.checks``).
CHECK_STATUS = dict(zip(CHECKS, (Status.NONFINITE_RESIDUAL, Status.NONFINITE_ENERGY), strict=True))
