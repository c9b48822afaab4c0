"""Errors raised by the flight software (``guidance``).

``guidance`` imports nothing of ``edl`` or ``correlator``, so it has its own root:

- :class:`GuidanceError` — root of every error raised by ``guidance``.
  - :class:`GuidanceInputError` — a bad argument or configuration value (names the field, the value and the
    allowed range). Also a :class:`ValueError`.
  - :class:`GuidanceSolveError` — the guidance optimisation did not return a usable solution (solver status,
    iterations and the problem's initial state in the message). Also a :class:`RuntimeError`. Raised inside
    :class:`guidance.law.PoweredDescentGuidance`; its public ``step`` catches it and falls back (counted).
"""


class GuidanceError(Exception):
    """Root of the errors raised by ``guidance`` (navigation and guidance flight software)."""


class GuidanceInputError(GuidanceError, ValueError):
    """An argument or configuration value is invalid (shape, finiteness, range or time order)."""


class GuidanceSolveError(GuidanceError, RuntimeError):
    """The powered-descent optimisation failed (infeasible, iteration limit, numerical failure).

    ``status`` is a short machine-readable reason (the Ipopt return status, ``"constraint_violation"``,
    ``"no_propellant"`` or ``"solver_exception"``), used to count fallbacks by reason.
    """

    def __init__(self, message: str, status: str = "error") -> None:
        super().__init__(message)
        self.status = status
