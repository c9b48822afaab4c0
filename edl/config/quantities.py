"""Field types of the scenario's numbers: one annotated type per kind of physical quantity, finite and in a range.

Every number a user can put in a scenario file goes through one of these (the pydantic sections of
:mod:`edl.config.scenario`, the tables of :mod:`edl.config.settings` and :mod:`edl.config.terrain`, and the
dataclass tables of :mod:`edl.config.bank`, :mod:`edl.config.link`, :mod:`edl.config.sensor`, checked by
:func:`edl.config._schema.check_dataclass_table`). A value is refused at load when it is NaN, infinite, a
boolean, or outside the kind's range; the message names the kind, the allowed range, its unit and why the
range is what it is (the caller adds the table, the key and the value), e.g.::

    [trajectory] altitude_m = 1000000000.0: expected a finite altitude in (0, 200000] m (EDL starts inside
    the atmosphere: Mars' entry interface is ~125 km, and rho(200 km) = rho0 exp(-200/11.1) ~ 1e-8 rho0)

Types: a module-level constant per kind (``Altitude_m``, ``Speed_mps``, ...); :func:`bounded` derives a
tighter range of the same kind for a field whose physics needs it (``bounded(Duration_s, hi=60.0)``). The
bounds are wide on purpose (every embedded scenario sits far inside them): they refuse the absurd (an
altitude of 1e9 m, a 100 ms physics step, a spin of 1e6 deg/s) and the non-finite, not the unusual.

Each type carries a :class:`Quantity` in its ``Annotated`` metadata (see :func:`quantity_of`), so the bounds
are introspectable (the property tests in tests/edl/config/test_fuzz.py use them).
"""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass
from typing import Annotated, Any

from pydantic import BeforeValidator, Field
from pydantic_core import PydanticCustomError


@dataclass(frozen=True)
class Quantity:
    """The range of one kind of quantity: ``lo``/``hi`` (None = unbounded, still finite), open or closed."""

    kind: str
    unit: str = ""
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    why: str = ""
    integer: bool = False

    @property
    def range_text(self) -> str:
        lo = "-inf" if self.lo is None else _num(self.lo)
        hi = "inf" if self.hi is None else _num(self.hi)
        left = "(" if self.lo_open or self.lo is None else "["
        right = ")" if self.hi_open or self.hi is None else "]"
        unit = f" {self.unit}" if self.unit else ""
        return f"{left}{lo}, {hi}{right}{unit}"

    def message(self) -> str:
        what = "an integer" if self.integer else "a finite number"
        why = f" ({self.why})" if self.why else ""
        return f"expected {what}: {self.kind} in {self.range_text}{why}"

    def contains(self, v: float) -> bool:
        """``v`` (an int or a float) is finite and in the range (exact for integers of any size)."""
        if isinstance(v, float) and not math.isfinite(v):
            return False
        if self.integer and isinstance(v, float) and not v.is_integer():
            return False
        if self.lo is not None and (v <= self.lo if self.lo_open else v < self.lo):
            return False
        return not (self.hi is not None and (v >= self.hi if self.hi_open else v > self.hi))

    def check(self, value: Any) -> Any:
        """Validate ``value`` before pydantic's own number parsing (so NaN/inf get this message, not the
        generic one); returns it unchanged (strings etc.: the base type refuses them, or parses them and
        :meth:`after` checks the result)."""
        if isinstance(value, bool):
            raise PydanticCustomError("quantity", "{msg}, not a boolean", {"msg": self.message()})
        if isinstance(value, int | float) and not self.contains(value):
            raise PydanticCustomError("quantity", "{msg}", {"msg": self.message()})
        return value

    def after(self, value: Any) -> Any:
        """The check again on the parsed value (a string that parsed as ``"nan"`` or ``"1e9"``)."""
        if isinstance(value, int | float) and not self.contains(value):
            raise PydanticCustomError("quantity", "{msg}", {"msg": self.message()})
        return value


def _num(x: float) -> str:
    if float(x).is_integer() and abs(x) < 1e15:
        return str(int(x))
    return f"{x:g}"


def _make(q: Quantity) -> Any:
    from pydantic import AfterValidator

    base = int if q.integer else float
    # allow_inf_nan=True: the Quantity's own check refuses NaN/inf with the range in the message
    extra = () if q.integer else (Field(allow_inf_nan=True),)
    return Annotated[base, *extra, BeforeValidator(q.check), AfterValidator(q.after), q]


def quantity(kind: str, unit: str = "", lo=None, hi=None, *, lo_open=False, hi_open=False, why="",
             integer=False) -> Any:  # fmt: skip
    """A new annotated field type: a finite ``float`` (or ``int`` with ``integer=True``) of ``kind``."""
    return _make(Quantity(kind, unit, lo, hi, lo_open, hi_open, why, integer))


def quantity_of(hint: Any) -> Quantity | None:
    """The :class:`Quantity` of an annotated type made here (None for any other type)."""
    for meta in getattr(hint, "__metadata__", ()):
        if isinstance(meta, Quantity):
            return meta
    return None


def bounded(kind_type: Any, **changes: Any) -> Any:
    """A type of the same kind as ``kind_type`` with some of its :class:`Quantity` fields changed
    (``lo``, ``hi``, ``lo_open``, ``hi_open``, ``why``)."""
    q = quantity_of(kind_type)
    if q is None:
        raise TypeError(f"{kind_type!r} is not a quantity type of edl.config.quantities")
    if ("lo" in changes or "hi" in changes) and "why" not in changes:
        changes["why"] = ""  # the kind's reason was for its own bounds
    return _make(dataclasses.replace(q, **changes))


def optional_quantities(hint: Any) -> list[Quantity]:
    """Every Quantity inside ``hint`` (through Optional / tuple / Union), for introspection."""
    out = []
    q = quantity_of(hint)
    if q is not None:
        return [q]
    for arg in typing.get_args(hint):
        out.extend(optional_quantities(arg))
    return out


# --------------------------------------------------------------------------------------------- the kinds
_ATMOSPHERE = (
    "EDL starts inside the atmosphere: Mars' entry interface is ~125 km, and rho(200 km) = "
    "rho0 exp(-200/11.1) ~ 1e-8 rho0"
)
_SITE_FRAME = "the site frame is flat local ENU: meaningless beyond ~1000 km on a 3390 km radius body"

Finite = quantity("a finite number")
"""Any finite number (no range of its own; prefer a kind below)."""
PosFinite = quantity("a positive number", lo=0.0, lo_open=True)
NonNegFinite = quantity("a non-negative number", lo=0.0)
Fraction = quantity("a fraction", "", 0.0, 1.0)
"""[0, 1]."""

Altitude_m = quantity("an altitude", "m", 0.0, 200_000.0, lo_open=True, why=_ATMOSPHERE)
"""Height above the site, (0, 200 km]: the embedded scenarios start at 2.6, 11.5 and 55 km."""
Offset_m = quantity("a horizontal offset from the site", "m", -1.0e6, 1.0e6, why=_SITE_FRAME)
"""East/north position in the site frame, [-1000, 1000] km (mars-edl starts 10 km west)."""
Length_m = quantity("a length", "m", 0.0, 1.0e7, lo_open=True,
                    why="larger than Mars (radius 3390 km)")  # fmt: skip
"""A positive size or distance, (0, 10 000 km]."""
NonNegLength_m = bounded(Length_m, lo_open=False)
Height_m = quantity("a height", "m", -30_000.0, 30_000.0,
                    why="Mars' relief spans -8 km (Hellas) to +22 km (Olympus Mons)")  # fmt: skip
Speed_mps = quantity("a speed", "m/s", 0.0, 10_000.0,
                     why="Mars entry is ~5.9 km/s (escape speed 5.0 km/s); above 10 km/s is not EDL")  # fmt: skip
WindSpeed_mps = quantity("a wind speed", "m/s", -300.0, 300.0,
                         why="Mars' strongest jets aloft are ~100-150 m/s")  # fmt: skip
Angle_deg = quantity("an angle", "deg", -360.0, 360.0, why="one turn either way")
SpinRate_dps = quantity("a rotation rate", "deg/s", -720.0, 720.0,
                        why="2 rev/s; MSL entered at 2 rpm (12 deg/s), the seed's run spins 45 deg/s")  # fmt: skip
AngularRate_radps = quantity("an angular rate", "rad/s", 0.0, 100.0, lo_open=True,
                             why="a bandwidth or rate above 100 rad/s exceeds the loops' sample rates")  # fmt: skip
Gain_per_s = quantity("a gain", "1/s", 0.0, 100.0, lo_open=True,
                      why="above the 50 Hz navigation rate it cannot act")  # fmt: skip
Damping = quantity("a damping ratio", "", 0.0, 10.0, lo_open=True)
Rate_hz = quantity("a rate", "Hz", 0.0, 10_000.0, lo_open=True,
                   why="a 100 us period; the clock ticks in whole physics steps")  # fmt: skip
Duration_s = quantity("a duration", "s", 0.0, 86_400.0, lo_open=True, why="a day: an EDL run lasts minutes")
NonNegDuration_s = bounded(Duration_s, lo_open=False)
Duration_ms = quantity("a duration", "ms", 0.0, 60_000.0, lo_open=True, why="a minute")
Time_ns = quantity("a time", "ns", 0, 86_400 * 10**9, integer=True, why="a day: an EDL run lasts minutes")
PhysicsStep_ns = quantity(
    "a physics step", "ns", 1_000, 10_000_000, integer=True,
    why="above 10 ms the stiff dynamics are not resolved: MuJoCo needs a constraint time constant >= 2 steps "
    "and the touchdown contacts use 20 ms (models/vehicle/vehicle.xml solref), the tether snatch is as fast; "
    "below 1 us a descent is ~1e9 steps",
)  # fmt: skip
Mass_kg = quantity("a mass", "kg", 0.0, 1.0e6, lo_open=True, why="1000 t; MSL entered at 3.3 t")
Inertia_kgm2 = quantity("a moment of inertia", "kg m^2", 0.0, 1.0e8, lo_open=True)
Area_m2 = quantity("an area", "m^2", 0.0, 1.0e4, lo_open=True)
Force_n = quantity("a force", "N", 0.0, 1.0e7, lo_open=True, why="10 MN per engine")
DragCoefficient = quantity("a drag coefficient", "", 0.0, 10.0, lo_open=True,
                           why="blunt bodies and canopies fly at 0.5-2")  # fmt: skip
Gravity_mps2 = quantity("a gravity", "m/s^2", 0.0, 100.0, lo_open=True, why="Jupiter's is 24.8 m/s^2")
Density_kgpm3 = quantity("a density", "kg/m^3", 0.0, 100.0, lo_open=True, why="Venus' surface is 65 kg/m^3")
Temperature_k = quantity("a temperature", "K", 0.0, 10_000.0, lo_open=True)
HeatRatio = quantity("a ratio of specific heats", "", 1.0, 5.0 / 3.0, lo_open=True,
                     why="1 < gamma <= 5/3 for any gas")  # fmt: skip
GasConstant = quantity("a specific gas constant", "J/(kg K)", 0.0, 1.0e4, lo_open=True,
                       why="hydrogen's is 4124")  # fmt: skip
Mach = quantity("a Mach number", "", 0.0, 50.0, lo_open=True)
Sigma = quantity("a standard deviation", "", 0.0, 1.0e6)
PeakRatio = quantity("a peak-to-sidelobe ratio", "", 0.0, 1.0e6, why="0 switches a PSR test off")
"""A non-negative 1-sigma (noise, error); the unit is the field's (see its name)."""
PosSigma = bounded(Sigma, lo_open=True)
NoiseDensity = quantity("a noise density", "unit/sqrt(Hz)", 0.0, 1.0, lo_open=True,
                        why="1 m/s^2/sqrt(Hz) is 500 times a navigation-grade accelerometer's")  # fmt: skip
Pixels = quantity("a size", "px", 0.0, 1.0e4, why="larger than any frame")
Count = quantity("a count", "", 0, 1_000_000, integer=True)
Seed = quantity("a seed", "", 0, 2**63 - 1, integer=True)
Isp_s = quantity("a specific impulse", "s", 0.0, 10_000.0, lo_open=True,
                 why="chemical engines give 200-460 s, ion engines ~3000 s")  # fmt: skip
Electrons = quantity("a charge", "e-", 0.0, 1.0e12)
AlbedoOffset = quantity("an albedo offset", "", -0.3, 0.3)
CanId = quantity("a CAN identifier", "", 0, 0x1FFFFFFF, integer=True, why="29 bits at most")


_BOUND_ERRORS = {"finite_number", "greater_than", "greater_than_equal", "less_than", "less_than_equal"}


def allowed_range(field_info: Any) -> str:
    """``"[lo, hi]"``-style text of a pydantic field's numeric bounds (its Quantity's or its ``Field(ge=...)``
    constraints'); ``""`` where it has none."""
    q = quantity_of(getattr(field_info, "annotation", None))
    if q is not None:
        return q.range_text
    lo = hi = None
    lo_open = hi_open = False
    for meta in getattr(field_info, "metadata", ()):
        for attr, is_lo, is_open in (("ge", True, False), ("gt", True, True), ("le", False, False),
                                     ("lt", False, True)):  # fmt: skip
            v = getattr(meta, attr, None)
            if v is not None:
                if is_lo:
                    lo, lo_open = v, is_open
                else:
                    hi, hi_open = v, is_open
    if lo is None and hi is None:
        return ""
    return Quantity("", "", lo, hi, lo_open, hi_open).range_text


def with_range(msg: str, err_type: str, field_info: Any) -> str:
    """``msg`` plus the allowed range, for pydantic's own bound / finite-number errors."""
    if err_type not in _BOUND_ERRORS or field_info is None:
        return msg
    rng = allowed_range(field_info)
    return f"{msg} (allowed: a finite number in {rng})" if rng else msg
