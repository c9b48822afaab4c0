"""Errors raised by the correlator device model.

Every input check raises one of these with a message that names the argument, what was wrong and how to fix
it. They derive from ``ValueError`` so generic callers can still catch bad input as such.
"""


class CorrelatorError(ValueError):
    """Base class of every error the correlator raises on bad input or a bad configuration."""


class SLMError(CorrelatorError):
    """An SLM description (operating curve, levels, measured table) is invalid or unknown."""


class BankFileError(CorrelatorError):
    """A filter-bank file is corrupt, has the wrong version or fails its checksum."""
