"""What a pose-set search returns (`DesignResult`), as scipy.optimize.least_squares reports it:
an integer `status`, its `message` from one termination table (`MESSAGES`) and `success`.

Every search (detmax, fedorov, best_random, anneal, portfolio, optimize) ends with one of the
statuses below; `success` is False only when a descent stopped at its iteration limit before a
local optimum (status 0), as least_squares' status 0 (max_nfev) is its one unsuccessful stop
that is not an error. Bad input raises (errors.py) instead of returning status -1.
"""
from dataclasses import dataclass, field

import numpy as np

ITERATION_LIMIT = 0     # a descent stopped at its iteration limit before a local optimum
LOCAL_OPTIMUM = 1       # every descent ended at a local optimum (no improving excursion or swap)
ALL_CANDIDATES = 2      # as many poses asked as candidates: nothing to choose
TIME_LIMIT = 3          # the wall-time budget was reached
CPU_LIMIT = 4           # the CPU-time budget was reached
TARGET = 5              # a set at or below the target cost was found
COUNT = 6               # the requested count (random sets, tempering steps) was run
STOPPED = 7             # the caller's stop() asked to stop (e.g. another portfolio member)

MESSAGES = {
    ITERATION_LIMIT: "iteration limit reached before a local optimum",
    LOCAL_OPTIMUM: "local optimum: no improving excursion or swap",
    ALL_CANDIDATES: "every candidate selected: nothing to choose",
    TIME_LIMIT: "wall-time budget reached",
    CPU_LIMIT: "CPU-time budget reached",
    TARGET: "target cost reached",
    COUNT: "requested count of sets or steps run",
    STOPPED: "stopped on request",
}


@dataclass
class DesignResult:
    """An optimized pose set (indices into the candidate set, sorted) and how it was found."""

    indices: np.ndarray
    cost: float
    criterion: str
    method: str
    restart_costs: np.ndarray = field(default_factory=lambda: np.zeros(0))
    restart_times: np.ndarray = field(default_factory=lambda: np.zeros(0))  # cumulative wall [s]
    restart_cpu: np.ndarray = field(default_factory=lambda: np.zeros(0))    # cumulative CPU [s]
    evaluations: int = 0              # designs scored (by closed-form bound or exactly)
    exact_evaluations: int = 0        # designs evaluated exactly
    time: float = 0.0
    status: int = LOCAL_OPTIMUM       # why the search stopped: a key of MESSAGES
    iterations: int = 0
    # portfolio: CPU seconds of the member that first held a set within the target, up to then
    target_cpu: float = float("nan")
    # planning.plan with certify: the certified lower bound on the optimum (design/bound.py)
    # and how far this set's cost can at most be above it [% of the bound]; nan: not computed
    bound: float = float("nan")
    bound_gap: float = float("nan")

    @property
    def message(self):
        """The termination table's text for `status`."""
        return MESSAGES[self.status]

    @property
    def success(self):
        """False only when a descent stopped at its iteration limit (status 0)."""
        return self.status != ITERATION_LIMIT

    @property
    def value(self):
        """Alias of `cost` (the criterion value; O-indices negated as in criteria.py)."""
        return self.cost

    @property
    def n_poses(self):
        """Number of selected poses."""
        return int(self.indices.size)
