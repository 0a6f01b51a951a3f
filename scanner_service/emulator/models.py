"""The Hokuyo models the emulator serves, each declared once: what VV and PP say, the sweep
the optics model casts, the commands the model lacks, and how it boots.

The driver knows none of this by name: it reads steps, resolution, front step, range limits
and speed from PP and the identity from VV (docs/scip.md §10 lists each fact's source). This
table is the emulator's side only.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from types import MappingProxyType

from scanner_service.emulator.echoes import RangeSource
from scanner_service.emulator.world import Sweep, World, default_world

VENDOR = "Hokuyo Automatic Co.,Ltd."


@dataclass(frozen=True, slots=True)
class Model:
    """One scanner model. ``sweep`` holds PP's numbers; ``rpm`` is PP's SCAN.

    ``product`` and ``firmware`` are VV's PROD and FIRM; ``modl`` is PP's and II's MODL.
    ``lacks`` lists the commands the model does not have, with the status it answers them
    with (``04`` for CR on a UTM [real]; ``0E`` for ME on a URG-04LX; docs/scip.md §10).
    ``hs_since`` is the firmware HS needs, on the models that have HS. ``scip1_at_boot``: the
    classic URG-04LX powers on speaking SCIP 1.1 and needs ``SCIP2.0``. ``port`` is how it is
    reached out of the box: a USB ACM device or Hokuyo's factory TCP address. ``rated_m`` is
    the spec sheet's guaranteed range (PP's DMAX is further: what the device may report).
    """

    name: str
    product: str
    firmware: str
    modl: str
    sweep: Sweep
    rpm: int
    lacks: MappingProxyType[str, str]
    rated_m: float
    hs_since: tuple[int, int, int] | None = None
    scip1_at_boot: bool = False
    port: str = "/dev/ttyACM0"

    @property
    def period(self) -> float:
        """The scan period (s) at the default motor speed."""
        return 60.0 / self.rpm

    def version(self, firmware: str, serial: str) -> dict[str, str]:
        """VV's fields."""
        return {
            "VEND": VENDOR,
            "PROD": self.product,
            "FIRM": firmware,
            "PROT": "SCIP 2.0",
            "SERI": serial,
        }

    def parameters(self) -> dict[str, str]:
        """PP's fields."""
        s = self.sweep
        return {
            "MODL": self.modl,
            "DMIN": str(s.dmin_mm),
            "DMAX": str(s.dmax_mm),
            "ARES": str(s.ares),
            "AMIN": str(s.amin),
            "AMAX": str(s.amax),
            "AFRT": str(s.afrt),
            "SCAN": str(self.rpm),
        }


ETHERNET = "socket://192.168.0.10:10940"  # the UST's and UTM-EW's factory address
_URG = Sweep()  # ARES 1024, steps 44..725 of 0..768, 20..5600 mm
_UTM = Sweep(ares=1440, amin=0, amax=1080, afrt=540, steps=1081, dmin_mm=23, dmax_mm=60000)
_UST10 = Sweep(ares=1440, amin=0, amax=1080, afrt=540, steps=1081, dmin_mm=20, dmax_mm=30000)
_UST20 = Sweep(ares=1440, amin=0, amax=1080, afrt=540, steps=1081, dmin_mm=20, dmax_mm=60000)
# The URG-04LX family has neither intensities nor multi-echo: GE, ME, HD... are undefined
# commands (0E) to it, and one report has them leave it silent until power-cycled
# (docs/scip.md §5.2, §5.4).
_URG_LACKS = MappingProxyType({c: "0E" for c in ("GE", "ME", "HD", "HE", "ND", "NE")})
# Multi-echo (HD/HE, ND/NE) is the UTM-30LX-EW's and the UST's (docs/scip.md §5.5); the plain
# UTM-30LX answers it as an undefined command [unverified].
_NO_MULTI_ECHO = {c: "0E" for c in ("HD", "HE", "ND", "NE")}
# CR on a UTM-30LX answers 04 [real]; HS 03, its "not supported", by analogy [unverified].
_UTM_LACKS = MappingProxyType({"CR": "04", "HS": "03", **_NO_MULTI_ECHO})
_UTM_EW_LACKS = MappingProxyType({"CR": "04", "HS": "03"})
# A UST's "command not supported" is 0F (hokuyolx's status table); that HS and CR get it is
# [unverified].
_UST_LACKS = MappingProxyType({"CR": "0F", "HS": "0F"})

_UG01 = Model(
    name="URG-04LX-UG01",
    product="SOKUIKI Sensor URG-04LX-UG01(Simple-URG)",
    firmware="3.4.03(17/Dec./2012)",
    modl=f"URG-04LX-UG01(Simple-URG)({VENDOR})",
    sweep=_URG,
    rpm=600,
    lacks=_URG_LACKS,
    rated_m=4,
    hs_since=(3, 2, 0),
)
_UTM30 = Model(
    name="UTM-30LX",
    product="SOKUIKI Sensor TOP-URG UTM-30LX",  # [real], as its firmware
    firmware="P.1.05(17/Apr./2009)",
    modl=f"UTM-30LX({VENDOR})",
    sweep=_UTM,
    rpm=2400,
    lacks=_UTM_LACKS,
    rated_m=30,
)


def _like(base: Model, name: str, **changes: object) -> Model:
    """``base`` under another name: PROD and MODL follow the name unless given."""
    named = {"name": name, "product": f"SOKUIKI Sensor {name}", "modl": name}
    return dataclasses.replace(base, **{**named, **changes})  # type: ignore[arg-type]


_UST10LX = _like(
    _UTM30,
    "UST-10LX",
    firmware="1.1.04(18/Sep./2014)",  # [unverified], as the EW's
    sweep=_UST10,
    lacks=_UST_LACKS,
    rated_m=10,
    port=ETHERNET,
)
MODELS: MappingProxyType[str, Model] = MappingProxyType(
    {
        m.name: m
        for m in (
            _UG01,
            # [real] PROD, FIRM (before 3.2.00: HS answers 03) and MODL of the fixtures' device
            _like(
                _UG01,
                "URG-04LX",
                firmware="3.1.04(02/Aug./2007)",
                modl=f"URG-04LX({VENDOR})",
                scip1_at_boot=True,
            ),
            _UTM30,
            _like(
                _UTM30,
                "UTM-30LX-EW",
                product="SOKUIKI Sensor TOP-URG UTM-30LX-EW",
                firmware="1.1.04(18/Sep./2013)",
                lacks=_UTM_EW_LACKS,
                port=ETHERNET,
            ),
            _UST10LX,
            _like(_UST10LX, "UST-20LX", sweep=_UST20, rated_m=20),
        )
    }
)
DEFAULT_MODEL = "URG-04LX-UG01"


def model_named(name: str) -> Model:
    """The model called ``name`` (case-insensitive); ``ValueError`` naming the choices."""
    for key, model in MODELS.items():
        if key.lower() == name.lower():
            return model
    msg = f"unknown model {name!r}: choose one of {', '.join(MODELS)}"
    raise ValueError(msg)


def world_for(model: Model, world: RangeSource | None) -> RangeSource:
    """``world`` (None: the built-in room) as ``model`` sees it: with the model's sweep."""
    seen = world if world is not None else default_world()
    if isinstance(seen, World) and seen.sweep != model.sweep:
        seen = dataclasses.replace(seen, sweep=model.sweep)
    return seen
