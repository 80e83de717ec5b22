"""Per-phase timing of the cycle, for ``bench/loop_profile.py``: where the real-time cycle's
time goes, beside the fast path's.

:class:`PhaseProfiler` replaces each phase's callable on one :class:`~rtht.cycle.Cycle` (the
HAL's ``read`` and ``write``, the record's sampling, the model's ``advance``, the compensator,
the interlocks, the record's packing and commit) by a wrapper that adds its duration, from two
``perf_counter_ns`` reads, to a preallocated array slot for the cycle; the loop's own work
around ``step`` (from the wake-up to the step, and from the step to the next sleep: status,
heartbeat, mailbox) is stamped by wrapping ``step`` and the sleeper. Nothing is allocated per
cycle and the stamps are dumped after the run. Each wrapper costs one extra call and two clock
reads (about 0.1-0.2 µs), so every phase reads that much high; the bench states it.

The real-time loop installs one when its environment has ``RTHT_LOOP_PROFILE=PATH.npz`` (the
bench sets it through LoopHost's ``env``), and writes the arrays there when the test ends.
"""

from __future__ import annotations

from array import array
from collections.abc import Callable
from pathlib import Path
from time import perf_counter_ns
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from rtht.cycle import Cycle

ENV = "RTHT_LOOP_PROFILE"
#: Phases inside Cycle.step, in the order they run, and the callable each one times.
STEP_PHASES = ("read", "sample", "model", "controller", "interlocks", "write", "record", "commit")
PHASES = ("wake", *STEP_PHASES, "step", "between")
_Step = Callable[[int, float, int], int]  # Cycle.step(k, lateness, t_wake_ns) -> trip flags


class PhaseProfiler:
    def __init__(self, cycle: Cycle, n: int) -> None:
        self.n = n
        self.k = -1  # the cycle being timed (set by the step wrapper)
        self.t_end = 0
        self.arrays = {p: array("q", bytes(8 * n)) for p in PHASES}
        hal, model, locks = cycle.hal, cycle.model, cycle.interlocks
        targets = {
            "read": (hal, "read"),
            "sample": (cycle, "_sample"),
            "model": (model, "advance"),
            "controller": (cycle, "_command"),
            "interlocks": (locks, "check"),
            "write": (hal, "write"),
            "record": (cycle, "_record"),
            "commit": (cycle, "_commit"),
        }
        for phase, (obj, name) in targets.items():
            setattr(obj, name, self._timed(getattr(obj, name), self.arrays[phase]))
        # this run's cycle times its own step: an instance attribute over the method
        cycle.step = self._timed_step(cycle.step)  # type: ignore[method-assign, assignment]

    def _timed(self, f: Callable[..., Any], slots: array) -> Callable[..., Any]:
        clock, me, n = perf_counter_ns, self, self.n

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = clock()
            r = f(*args, **kwargs)
            k = me.k
            if 0 <= k < n:
                slots[k] += clock() - t0
            return r

        return timed

    def _timed_step(self, step: _Step) -> _Step:
        clock, me, n = perf_counter_ns, self, self.n
        a_step, a_wake = self.arrays["step"], self.arrays["wake"]

        def timed_step(k: int, lateness: float, t_wake_ns: int) -> int:
            me.k = k
            t0 = clock()
            r = step(k, lateness, t_wake_ns)
            t1 = clock()
            if k < n:
                a_step[k] = t1 - t0
                a_wake[k] = t0 - t_wake_ns  # wake-up (the loop's clock read) to the step
            me.t_end = t1
            return r

        return timed_step

    def timed_sleep(self, sleep_until: Callable[[int], None]) -> Callable[[int], None]:
        """The sleeper's ``sleep_until`` stamping the loop's work since the last step."""
        clock, me, n = perf_counter_ns, self, self.n
        a_between = self.arrays["between"]

        def timed_sleep_until(deadline: int) -> None:
            k = me.k
            if 0 <= k < n and me.t_end:
                a_between[k] = clock() - me.t_end
                me.t_end = 0
            sleep_until(deadline)

        return timed_sleep_until

    def dump(self, path: str | Path) -> None:
        count = min(self.k + 1, self.n)
        cols = {p: np.frombuffer(a, np.int64)[:count] for p, a in self.arrays.items()}
        np.savez(path, allow_pickle=False, **cols)  # int64 columns: nothing to pickle
