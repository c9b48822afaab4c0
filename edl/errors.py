"""Errors raised by the world and the harness (``edl``).

``correlator`` and ``guidance`` must not import ``edl``, so each layer has its own root:
``correlator.errors.CorrelatorError`` (device model, bank files) and ``guidance.errors.GuidanceError``
(navigation and guidance). Here:

- :class:`MocSimError` — root of the harness errors.
  - :class:`ScenarioError` — a scenario file or section is invalid (names the field, value and range).
  - :class:`TerrainError` — bad terrain input (DEM raster, parameters, cache).
  - :class:`WorldError` — the MuJoCo world cannot be built or stepped (MuJoCo warnings become this).
  - :class:`RenderError` — a camera/renderer cannot produce the requested frame.
  - :class:`LinkError` — CAN link configuration or bus failure.
"""


class MocSimError(Exception):
    """Root of the errors raised by ``edl`` (the harness)."""


class ScenarioError(MocSimError, ValueError):
    """A scenario file or one of its sections is invalid."""


class TerrainError(MocSimError, ValueError):
    """Terrain input (DEM raster, parameters or cache) is invalid."""


class WorldError(MocSimError, RuntimeError):
    """The MuJoCo world failed to compile or step, or MuJoCo raised a warning."""


class RenderError(MocSimError, RuntimeError):
    """A renderer could not produce the requested frame."""


class LinkError(MocSimError, RuntimeError):
    """CAN link configuration error or bus failure."""
