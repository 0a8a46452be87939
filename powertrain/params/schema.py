"""The Cat 980G SII parameter schema: one frozen dataclass per TOML table (thesis chapters 3-9).

The fields are the schema (declared with :func:`powertrain.params.binding.param`): name = TOML key with its
unit suffix, kind, value checks.  The cross-field checks are :mod:`powertrain.params.checks`; derived
friction-element values (eq. 43-44, 62-66) come from :mod:`powertrain.equations`.
"""
from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, ClassVar

import numpy as np

from .. import equations, units
from .binding import flatten, param, schema_fields, split_key, to_plain

#: How the packaged parameter file is named in messages and metadata.
PACKAGED_FILE = "powertrain/data/cat980g_sii.toml"

#: The model's fixed transmission structure (thesis ch. 6: equations derived for this layout).
N_BODIES, N_GEAR_SETS, N_CLUTCHES = 8, 5, 6
DIRECTIONAL_CLUTCHES = (1, 2)        # thesis table 1: 1 reverse, 2 forward; 3-6 speed clutches
GRAVITY_MPS2 = 9.80665


@dataclass(frozen=True, eq=False)
class MetaParams:
    _source_mode: ClassVar[str] = "none"
    name: str = param("str", doc="parameter set name")
    description: str = param("str", doc="what the set describes")


@dataclass(frozen=True, eq=False)
class TorqueMap:
    """Engine map (eq. 1): ``torque_Nm[i, j]`` at ``fuel_rack_pct[i]``, ``speed_rpm[j]``."""
    _source_mode: ClassVar[str] = "table"
    speed_rpm: np.ndarray = param("array", "axis", "pos")
    fuel_rack_pct: np.ndarray = param("array", "axis", "pct")
    torque_Nm: np.ndarray = param("matrix")


@dataclass(frozen=True, eq=False)
class EngineParams:
    """Thesis ch. 3, eq. 1-5."""
    _source_mode: ClassVar[str] = "key"
    inertia_kgm2: float = param("float", "pos", doc="J_E eq. 4: engine + flywheel + converter impeller")
    fuel_rack_lag_s: float = param("float", "pos", doc="t_FR eq. 3")
    low_idle_rpm: float = param("float", "pos", doc="governor set point at 0 % pedal")
    high_idle_rpm: float = param("float", "pos", doc="governor set point at 100 % pedal")
    governor_droop_rpm: float = param("float", "pos", doc="full rack -> zero rack speed band")
    accessory_c0_Nm: float = param("float", "nonneg", doc="eq. 2 constant")
    accessory_c1_Nm_per_rpm: float = param("float", "nonneg", doc="eq. 2 linear")
    accessory_c2_Nm_per_rpm2: float = param("float", "nonneg", doc="eq. 2 quadratic")
    torque_map: TorqueMap = param("table", cls=TorqueMap)

    def governor_rack_pct(self, speed_rpm: float, pedal_pct: float) -> float:
        """Rack demand of the droop governor: clamp((n_set - n) / droop, 0, 1) * 100."""
        n_set = self.low_idle_rpm + pedal_pct / 100.0 * (self.high_idle_rpm - self.low_idle_rpm)
        return min(max((n_set - speed_rpm) / self.governor_droop_rpm, 0.0), 1.0) * 100.0

    def map_torque_Nm(self, speed_rpm: float, rack_pct: float) -> float:
        """Eq. 1, bilinear interpolation in the map (clamped at its edges)."""
        m = self.torque_map
        col = np.array([np.interp(speed_rpm, m.speed_rpm, row) for row in m.torque_Nm])
        return float(np.interp(rack_pct, m.fuel_rack_pct, col))

    def accessory_torque_Nm(self, speed_rpm: float) -> float:
        """Eq. 2 (speed terms)."""
        return self.accessory_c0_Nm + self.accessory_c1_Nm_per_rpm * speed_rpm + \
            self.accessory_c2_Nm_per_rpm2 * speed_rpm ** 2


@dataclass(frozen=True, eq=False)
class ConverterParams:
    """Thesis ch. 4, eq. 9-11 (static model, reference torques at the test impeller speed)."""
    _source_mode: ClassVar[str] = "key"
    test_impeller_speed_rpm: float = param("float", "pos")
    speed_ratio: np.ndarray = param("array", "axis")
    impeller_torque_Nm: np.ndarray = param("array")
    turbine_torque_Nm: np.ndarray = param("array")
    torque_lag_s: float = param("float", "nonneg", doc="optional first-order lag, 0 = off")

    def torques_Nm(self, speed_ratio: float, impeller_speed_rpm: float) -> tuple[float, float]:
        """(impeller, turbine) torque by eq. 10-11."""
        scale = (impeller_speed_rpm / self.test_impeller_speed_rpm) ** 2
        return (float(np.interp(speed_ratio, self.speed_ratio, self.impeller_torque_Nm)) * scale,
                float(np.interp(speed_ratio, self.speed_ratio, self.turbine_torque_Nm)) * scale)


@dataclass(frozen=True, eq=False)
class BodyParams:
    """Thesis table 2: a transmission body and the gear-set members it joins."""
    _source_mode: ClassVar[str] = "table"
    number: int = param("int", "count")
    name: str = param("str")
    members: tuple[str, ...] = param("strlist")


@dataclass(frozen=True, eq=False)
class PlanetarySet:
    """Thesis table 3 and eq. 96-100: theta_sun - theta_carrier (1 + e) + theta_ring e = const."""
    _source_mode: ClassVar[str] = "table"
    name: str = param("str")
    sun_teeth: int = param("int", "count")
    ring_teeth: int = param("int", "count")
    sun_body: int = param("int", "count")
    carrier_body: int = param("int", "count")
    ring_body: int = param("int", "count")

    @property
    def e(self) -> float:
        """Ring over sun teeth."""
        return self.ring_teeth / self.sun_teeth


@dataclass(frozen=True, eq=False)
class ClutchParams:
    """Thesis ch. 7 (eq. 43-44) and the pressure profiles of section 7.2."""
    _source_mode: ClassVar[str] = "table"
    number: int = param("int", "count")
    name: str = param("str")
    kind: str = param("enum", choices=("directional", "speed"))
    body: int = param("int", "count")
    other_body: int = param("int", "nonneg", doc="0 = housing")
    friction_coefficient: float = param("float", "mu")
    outer_diameter_mm: float = param("float", "pos")
    inner_diameter_mm: float = param("float", "pos")
    friction_surfaces_count: int = param("int", "count")
    piston_area_cm2: float = param("float", "pos")
    return_spring_force_N: float = param("float", "nonneg")
    max_pressure_kPa: float = param("float", "pos")
    fill_delay_s: float = param("float", "nonneg")
    onramp_time_s: np.ndarray = param("array", "axis", "nonneg")
    onramp_pressure_kPa: np.ndarray = param("array", "nonneg")
    dump_time_s: np.ndarray = param("array", "axis", "nonneg")
    dump_fraction: np.ndarray = param("array", "frac")
    current_mA: np.ndarray = param("array", "axis", "nonneg")
    current_pressure_kPa: np.ndarray = param("array", "nonneg")
    proportional_lag_s: float = param("float", "nonneg")
    piston_stroke_mm: float = param("float", "pos", doc="hydraulic model: piston stroke to the pack")
    feed_flow_area_mm2: float = param("float", "pos", doc="hydraulic model: feed orifice Cd A")
    exhaust_flow_area_mm2: float = param("float", "pos", doc="hydraulic model: exhaust orifice Cd A")
    chamber_compliance_cm3_per_MPa: float = param("float", "pos", doc="hydraulic model: chamber compliance")
    modulation_lag_s: float = param("float", "pos", doc="hydraulic model: modulating regulator lag (on/off)")

    @property
    def mean_radius_m(self) -> float:
        """Eq. 44 with the diameters in metres (gives the mean radius)."""
        return equations.mean_radius_m(self.outer_diameter_mm, self.inner_diameter_mm)

    def capacity_Nm(self, pressure_kPa: float | None = None) -> float:
        """Eq. 43: (p A - F_spring)^+ f r_m n_s; ``None`` = at max pressure."""
        return equations.clutch_capacity_Nm(self, self.max_pressure_kPa if pressure_kPa is None else pressure_kPa)


@dataclass(frozen=True, eq=False)
class TransmissionParams:
    """Thesis ch. 5-6 and appendix B."""
    _source_mode: ClassVar[str] = "key"
    efficiency: float = param("float", "eff")
    efficiency_rule: str = param("enum", choices=("power_flow", "thesis"),
                                 doc="6.5 efficiency by the power-flow direction (LossyGear) or always x eta")
    input_inertia_kgm2: float = param("float", "pos")
    intermediate_inertia_kgm2: float = param("float", "pos")
    solenoid_type: str = param("enum", choices=("on_off", "proportional", "pressure"))
    input_body: int = param("int", "count")
    intermediate_body: int = param("int", "count")
    output_body: int = param("int", "count")
    bodies: tuple[BodyParams, ...] = param("tables", cls=BodyParams)
    gear_sets: tuple[PlanetarySet, ...] = param("tables", cls=PlanetarySet)
    clutches: tuple[ClutchParams, ...] = param("tables", cls=ClutchParams)
    tieup_capacity_fraction: float = param("float", "frac", doc="engaged threshold for the tie-up fault")
    clutch_model: str = param("enum", choices=("table", "hydraulic"), doc="7.2 profiles or the hydraulic fill model")
    pump_flow_L_per_min: float = param("float", "pos", doc="hydraulic model: pump flow shared by the clutches")
    oil_density_kg_per_m3: float = param("float", "pos", doc="hydraulic model: oil density")

    def clutch(self, number: int) -> ClutchParams:
        return self.clutches[number - 1]


@dataclass(frozen=True, eq=False)
class TransferCaseParams:
    """Thesis ch. 8 (eq. 45-52)."""
    _source_mode: ClassVar[str] = "key"
    model: str = param("enum", choices=("compliant", "approximate", "open"))
    ratio: float = param("float", "pos")
    inertia_kgm2: float = param("float", "pos", doc="J_TC of eq. 45 (compliant model)")
    front_shaft_stiffness_Nm_per_rad: float = param("float", "pos")
    rear_shaft_stiffness_Nm_per_rad: float = param("float", "pos")
    front_shaft_damping_Nms_per_rad: float = param("float", "pos")
    rear_shaft_damping_Nms_per_rad: float = param("float", "pos")


@dataclass(frozen=True, eq=False)
class AxleParams:
    """Thesis ch. 9.1-9.2 (eq. 57-61), front and rear identical."""
    _source_mode: ClassVar[str] = "key"
    differential_ratio: float = param("float", "pos")
    final_drive_ratio: float = param("float", "pos")
    wheel_inertia_kgm2: float = param("float", "pos")


@dataclass(frozen=True, eq=False)
class BrakeParams:
    """Thesis ch. 9.3-9.4 (eq. 62-66), per wheel, inboard of the final drive."""
    _source_mode: ClassVar[str] = "key"
    service_friction_coefficient: float = param("float", "mu")
    service_outer_diameter_mm: float = param("float", "pos")
    service_inner_diameter_mm: float = param("float", "pos")
    service_friction_surfaces_count: int = param("int", "count")
    service_piston_area_cm2: float = param("float", "pos")
    service_max_pressure_kPa: float = param("float", "pos")
    service_slope_holding_deg: float = param("float", "slope")
    parking_slope_holding_deg: float = param("float", "slope")


@dataclass(frozen=True, eq=False)
class VehicleParams:
    _source_mode: ClassVar[str] = "key"
    mass_kg: float = param("float", "pos")
    wheelbase_m: float = param("float", "pos")
    cg_height_m: float = param("float", "pos")
    cg_to_front_axle_m: float = param("float", "pos")
    rolling_resistance_coefficient: float = param("float", "crr")


@dataclass(frozen=True, eq=False)
class TireParams:
    _source_mode: ClassVar[str] = "key"
    rolling_radius_m: float = param("float", "pos")
    peak_friction_coefficient: float = param("float", "mu")
    slip_stiffness_per_load: float = param("float", "pos")
    relaxation_length_m: float = param("float", "pos")
    low_speed_damping_ratio: float = param("float", "pos", doc="contact-patch damping at standstill")
    damping_fade_speed_mps: float = param("float", "pos", doc="speed over which that damping fades")


@dataclass(frozen=True, eq=False)
class Params:
    """The resolved parameter set.  Compare two sets with :meth:`digest`."""
    _source_mode: ClassVar[str] = "none"
    meta: MetaParams = param("table", cls=MetaParams)
    engine: EngineParams = param("table", cls=EngineParams)
    torque_converter: ConverterParams = param("table", cls=ConverterParams)
    transmission: TransmissionParams = param("table", cls=TransmissionParams)
    transfer_case: TransferCaseParams = param("table", cls=TransferCaseParams)
    axles: AxleParams = param("table", cls=AxleParams)
    brakes: BrakeParams = param("table", cls=BrakeParams)
    vehicle: VehicleParams = param("table", cls=VehicleParams)
    tire: TireParams = param("table", cls=TireParams)
    #: the file the values came from (``PACKAGED_FILE`` for the packaged one)
    source_file: str = field(default=PACKAGED_FILE)
    #: the applied overrides, dotted key -> parsed value, in the order given
    overrides: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))
    #: provenance note of every value, by dotted key (overridden keys say so)
    sources: Mapping[str, str] = field(default_factory=lambda: MappingProxyType({}), repr=False)

    # -- views --------------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The values in the file's shape (plain lists, floats and ints; no provenance)."""
        return {f.name: to_plain(getattr(self, f.name)) for f in schema_fields(Params)}

    def digest(self) -> str:
        """sha256 (hex) of the canonical JSON of :meth:`to_dict` (computed once: the set is frozen; a
        campaign asks it for every case, 1.5 ms each)."""
        d = self.__dict__.get("_digest")
        if d is None:
            blob = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"), ensure_ascii=True,
                              allow_nan=False)
            d = hashlib.sha256(blob.encode()).hexdigest()
            object.__setattr__(self, "_digest", d)
        return d

    def metadata(self) -> dict[str, str]:
        """Strings for a recording's metadata record."""
        return {"param_file": self.source_file,
                "param_overrides": json.dumps(dict(self.overrides), sort_keys=True, default=str),
                "param_digest": self.digest(),
                "param_name": self.meta.name}

    def flat(self) -> list[tuple[str, Any, str | None]]:
        """(dotted key, value, unit suffix) of every value, in file order."""
        return list(flatten(self, ""))

    def get(self, dotted_key: str) -> Any:
        """The value at a dotted key (``"transmission.clutches.3.body"``)."""
        node: Any = self
        for part in split_key(dotted_key):
            if isinstance(node, tuple):
                node = node[int(part) - 1]
            else:
                node = getattr(node, part)
        return node

    # -- derived (thesis eq. 62-66) -----------------------------------------------------------------
    @property
    def service_brake_torque_per_wheel_Nm(self) -> float:
        """Eq. 62-63 at 100 % pedal, at the wheel (brake inboard of the final drive)."""
        return equations.service_brake_torque_Nm(self)

    @property
    def parking_brake_torque_per_wheel_Nm(self) -> float:
        """Eq. 66: T_PB = T_SB sin(theta_PB) / sin(theta_SB)."""
        return equations.parking_brake_torque_Nm(self)

    def __repr__(self) -> str:
        return (f"Params({self.meta.name!r}, source_file={self.source_file!r}, "
                f"overrides={dict(self.overrides)!r}, digest={self.digest()[:12]}...)")


def selfcheck() -> None:
    """Every unit-carrying schema key ends in a registered unit suffix (run by the tests)."""
    seen = set()

    def visit(cls) -> None:
        if cls in seen:
            return
        seen.add(cls)
        for f in schema_fields(cls):
            kind = f.metadata["kind"]
            if kind in ("table", "tables"):
                visit(f.metadata["cls"])
            elif kind in ("float", "int", "array", "matrix"):
                if units.split_unit(f.name)[1] is None and f.name not in _IDENTIFIERS:
                    raise AssertionError(f"{cls.__name__}.{f.name}: no unit suffix")
    visit(Params)


#: integer keys that are identifiers (body / entry numbers), not quantities with a unit
_IDENTIFIERS = frozenset({"number", "body", "other_body", "sun_body", "carrier_body", "ring_body",
                          "input_body", "intermediate_body", "output_body"})
