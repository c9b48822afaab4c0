"""Progress shown to the user: one machinery (tqdm on stderr) for the flight and for bank planning.

- :class:`AltitudeBar`: a flight's bar over the height descended, m; its total is the height above the
  target at the start, so it ends at touchdown, whatever the flight's duration.
- :class:`StepBar`: a bar over counted work items (the planner's bands and filters) with elapsed time and
  ETA, and a :meth:`~StepBar.note` line for what is being done.
"""

from __future__ import annotations

import sys
from collections.abc import Callable

UPDATE_EVERY_NS = 1_000_000_000
"""The flight bar refreshes once per simulated second."""


class AltitudeBar:
    """tqdm bar over the height descended (m), refreshed once per simulated second.

    ``height`` returns the vehicle's current height above the target, m; the total is its value at
    construction.
    """

    def __init__(self, desc: str, height: Callable[[], float]) -> None:
        from tqdm import tqdm

        self.height = height
        self.h0 = max(float(height()), 1.0)
        self.bar = tqdm(total=round(self.h0), unit="m", desc=desc, file=sys.stderr)
        self._last_ns = 0

    def update(self, t_ns: int) -> None:
        if t_ns - self._last_ns < UPDATE_EVERY_NS:
            return
        self._last_ns = t_ns
        done = min(max(self.h0 - float(self.height()), 0.0), self.h0)
        self.bar.n = round(done)
        self.bar.refresh()

    def finish(self) -> None:
        """Touchdown: the bar is full."""
        self.bar.n = self.bar.total
        self.bar.refresh()

    def close(self) -> None:
        self.bar.close()


class StepBar:
    """tqdm bar over ``total`` work items (elapsed and ETA), with a status note.

    ``total`` may be unknown at first (None: a counter while the work is being planned); :meth:`start`
    sets it and restarts the clock once it is known. :meth:`write` prints a line without breaking the bar.
    """

    def __init__(self, desc: str, total: int | None = None, unit: str = "filter") -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=None if total is None else int(total), unit=unit, desc=desc, file=sys.stderr)

    def note(self, text: str) -> None:
        self.bar.set_postfix_str(text, refresh=True)

    def start(self, total: int) -> None:
        """The work is counted now: ``total`` items from zero, elapsed time and ETA from now."""
        postfix = self.bar.postfix
        self.bar.reset(total=int(total))
        if postfix:
            self.bar.set_postfix_str(postfix, refresh=True)

    def advance(self, n: int = 1) -> None:
        self.bar.update(n)

    def write(self, line: str, file=None) -> None:
        """Print ``line`` (to stdout by default) above the bar."""
        self.bar.write(line, file=file if file is not None else sys.stdout)

    def close(self) -> None:
        self.bar.close()
