"""Typed, validated configuration loaded from YAML.

Every file under ``config/`` maps onto a frozen pydantic model. Loading goes through :func:`load_yaml_model`,
which turns YAML syntax errors and validation failures into one-line :class:`~hil.errors.ConfigError`
messages naming the file and the key (``config/plant.yaml: motor.rs_ohm: Input should be greater than 0``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_serializer, model_validator
from pydantic_core import PydanticCustomError

from hil.errors import ConfigError
from hil.yaml_io import (REPO_ROOT, _display, _format_validation_error, _validate, load_yaml_model,  # noqa: F401
                         read_yaml)

CONFIG_DIR = REPO_ROOT / "config"
SCENARIO_DIR = CONFIG_DIR / "scenarios"
DEFAULT_PLANT_CONFIG = CONFIG_DIR / "plant.yaml"
DEFAULT_GAINS_CONFIG = CONFIG_DIR / "controllers.yaml"

#: the CAN cycle the DBC's fast frames run at (GenMsgCycleTime 1 ms): every schedule is built on it
CAN_CYCLE_HZ = 1000.0
#: the fastest physics substep the numba kernel is meant for (a 2 GHz substep would simulate for days)
MAX_SUBSTEP_HZ = 1_000_000.0


class StrictModel(BaseModel):
    """The base of every configuration model: immutable, no unknown keys, and no ``.inf``/``.nan`` anywhere
    (pydantic's own ``allow_inf_nan`` switch: a physical quantity, gain or duration is a finite number).
    Models elsewhere (controller gains next to their controllers) derive from this too."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


_Frozen = StrictModel


# --------------------------------------------------------------------------------------------- plant
class MotorParams(_Frozen):
    """dq PMSM parameters (paper Table 1)."""

    rs_ohm: float = Field(0.48, gt=0)
    ld_h: float = Field(3.5e-3, gt=0)
    lq_h: float = Field(3.5e-3, gt=0)
    flux_wb: float = Field(0.145, gt=0)
    pole_pairs: int = Field(4, ge=1)
    rated_power_w: float = Field(35000, gt=0)
    rated_speed_rpm: float = Field(3000, gt=0)
    rated_torque_nm: float = Field(150, gt=0)

    @property
    def torque_constant(self) -> float:
        """Kt = 1.5 * p * flux  [N*m/A] (amplitude-invariant Park transform, id = 0)."""
        return 1.5 * self.pole_pairs * self.flux_wb


class MechanicsParams(_Frozen):
    inertia_kgm2: float = Field(0.10, gt=0)
    friction_nms_per_rad: float = Field(0.005, ge=0)


class InverterParams(_Frozen):
    vdc_v: float = Field(750.0, gt=0)
    i_max_a: float = Field(250.0, gt=0)
    pwm_hz: float = Field(10000.0, gt=0)
    # torque mode: MTPA + field-weakening references from the measured speed and DC link (README "Envelope")
    field_weakening: bool = True
    voltage_margin: float = Field(0.01, ge=0, lt=0.5)  # share of Vdc/sqrt(3) kept for current transients

    @property
    def v_max(self) -> float:
        """Largest dq voltage magnitude in the SVPWM linear range: Vdc / sqrt(3)."""
        return self.vdc_v / math.sqrt(3.0)


class CurrentLoopParams(_Frozen):
    rate_hz: float = Field(10000.0, gt=0, le=MAX_SUBSTEP_HZ)
    bandwidth_hz: float = Field(500.0, gt=0)
    decoupling: bool = True


class SimulationParams(_Frozen):
    substep_hz: float = Field(20000.0, gt=0, le=MAX_SUBSTEP_HZ)
    cycle_hz: float = Field(CAN_CYCLE_HZ, gt=0)

    @model_validator(mode="after")
    def _integer_ratio(self) -> SimulationParams:
        if self.cycle_hz != CAN_CYCLE_HZ:
            raise ValueError(f"cycle_hz must be {CAN_CYCLE_HZ:g}: the DBC's fast frames (INV_Feedback, "
                             f"MCU_CurrentCmd) run every {1e3 / CAN_CYCLE_HZ:g} ms and every schedule is built on it")
        ratio = self.substep_hz / self.cycle_hz
        if abs(ratio - round(ratio)) > 1e-9:
            raise ValueError("substep_hz must be an integer multiple of cycle_hz")
        return self


class VehicleParams(_Frozen):
    mass_kg: float = Field(1200.0, gt=0)
    rolling_coeff: float = Field(0.012, ge=0)
    drag_coeff: float = Field(0.30, ge=0)
    frontal_area_m2: float = Field(2.1, ge=0)
    air_density_kgm3: float = Field(1.2, ge=0)
    wheel_radius_m: float = Field(0.29, gt=0)
    gear_ratio: float = Field(7.0, gt=0)
    gear_efficiency: float = Field(0.95, gt=0, le=1)
    gravity_ms2: float = Field(9.81, gt=0)

    @property
    def reflected_inertia(self) -> float:
        """Vehicle mass seen at the motor shaft: m * Rw^2 / (G^2 * eta)  [kg*m^2]."""
        return self.mass_kg * self.wheel_radius_m**2 / (self.gear_ratio**2 * self.gear_efficiency)


class BatteryParams(_Frozen):
    """The traction pack (hil.plant.battery): cells in series x parallel, the cell's OCV curve and resistance,
    the BMS's pack current limits. Sources in config/plant.yaml."""

    cells_series: int = Field(192, ge=1)
    cells_parallel: int = Field(12, ge=1)
    cell_capacity_ah: float = Field(4.2, gt=0)
    cell_resistance_ohm: float = Field(0.020, ge=0)
    ocv_soc: tuple[float, ...] = (0.0, 0.0151, 0.0452, 0.0955, 0.1508, 0.2915, 0.4573, 0.8342, 0.9497, 1.0)
    ocv_cell_v: tuple[float, ...] = (2.5061, 2.8981, 3.1461, 3.3231, 3.4218, 3.5737, 3.7017, 4.0637, 4.1009,
                                     4.1932)
    soc_start: float = Field(0.9, ge=0, le=1)
    max_discharge_a: float = Field(150.0, gt=0)
    max_charge_a: float = Field(50.0, gt=0)

    @model_validator(mode="after")
    def _curve(self) -> BatteryParams:
        soc, v = self.ocv_soc, self.ocv_cell_v
        if len(soc) != len(v) or len(soc) < 2:
            raise ValueError("ocv_soc and ocv_cell_v need the same number of points (at least 2)")
        if list(soc) != sorted(set(soc)) or soc[0] != 0.0 or soc[-1] != 1.0:
            raise ValueError("ocv_soc must rise strictly from 0 to 1")
        if any(x <= 0 for x in v):
            raise ValueError("ocv_cell_v must be positive")
        return self

    @property
    def resistance_ohm(self) -> float:
        return self.cell_resistance_ohm * self.cells_series / self.cells_parallel

    @property
    def capacity_ah(self) -> float:
        return self.cell_capacity_ah * self.cells_parallel


class LossParams(_Frozen):
    """Inverter conduction/switching and machine iron-loss parameters (hil.plant.losses; sources in
    config/plant.yaml)."""

    inverter_v0_v: float = Field(0.9, ge=0)
    inverter_r_ohm: float = Field(2.5e-3, ge=0)
    inverter_esw_j: float = Field(0.040, ge=0)
    inverter_esw_ref_a: float = Field(400.0, gt=0)
    inverter_esw_ref_v: float = Field(600.0, gt=0)
    iron_kh_w_per_hz: float = Field(0.5, ge=0)
    iron_ke_w_per_hz2: float = Field(1.0e-3, ge=0)


class PlantConfig(_Frozen):
    motor: MotorParams = MotorParams()
    mechanics: MechanicsParams = MechanicsParams()
    inverter: InverterParams = InverterParams()
    current_loop: CurrentLoopParams = CurrentLoopParams()
    simulation: SimulationParams = SimulationParams()
    vehicle: VehicleParams = VehicleParams()
    battery: BatteryParams = BatteryParams()
    losses: LossParams = LossParams()

    @model_validator(mode="after")
    def _rates(self) -> PlantConfig:
        sub = self.simulation.substep_hz / self.current_loop.rate_hz
        cyc = self.current_loop.rate_hz / self.simulation.cycle_hz
        if abs(sub - round(sub)) > 1e-9 or round(sub) < 1:
            raise ValueError("simulation.substep_hz must be an integer multiple of current_loop.rate_hz")
        if abs(cyc - round(cyc)) > 1e-9 or round(cyc) < 1:
            raise ValueError("current_loop.rate_hz must be an integer multiple of simulation.cycle_hz")
        if self.inverter.pwm_hz != self.current_loop.rate_hz:
            raise ValueError("inverter.pwm_hz must equal current_loop.rate_hz: the current loop runs once per "
                             "PWM period, and that period is the modelled voltage delay")
        return self


# ---------------------------------------------------------------------------------------- controllers
class GainSet(_Frozen):
    """One named gain set: a ``description`` and one group per controller, keyed by its registered name
    (``pi: {kp: .., ki: ..}``), each validated by that controller's own gain model
    (:attr:`hil.control.registry.ControllerSpec.gains`). A set need not name every controller; using one
    it does not name is an error then (:meth:`of`)."""

    description: str = ""
    groups: dict[str, Any] = Field(default_factory=dict)

    @model_validator(mode="before")
    @classmethod
    def _groups_by_controller(cls, data: Any) -> Any:
        if not isinstance(data, dict) or "groups" in data:
            return data
        from hil.control import registry

        groups = {}
        for name, raw in data.items():
            if name == "description":
                continue
            if name not in registry.names():
                raise PydanticCustomError("unknown_controller", "{name}: unknown controller (known: {known})",
                                          {"name": name, "known": ", ".join(registry.names())})
            try:
                groups[name] = registry.get(name).gains.model_validate(raw)
            except ValidationError as exc:
                first = exc.errors()[0]
                loc = ".".join(str(p) for p in (name, *first["loc"]))
                got = "" if isinstance(first.get("input"), (dict, list)) else f" (got {first.get('input')!r})"
                raise PydanticCustomError("gains", "{loc}: {msg}{got}",
                                          {"loc": loc, "msg": first["msg"], "got": got}) from None
        return {"description": data.get("description", ""), "groups": groups}

    @model_serializer(mode="plain")
    def _flat(self) -> dict[str, Any]:
        """The YAML layout back (``description`` and one mapping per controller)."""
        return {"description": self.description, **{k: v.model_dump() for k, v in self.groups.items()}}

    def of(self, controller: str) -> Any:
        """The validated gain group of ``controller``; a ConfigError if this set has none."""
        try:
            return self.groups[controller]
        except KeyError:
            raise ConfigError(f"the gain set has no gains for controller {controller!r} "
                              f"(it has: {', '.join(self.groups) or 'none'})") from None

    def replaced(self, **groups: Any) -> GainSet:
        """A copy with the groups of the given controllers (names with ``_`` for ``-``) replaced by new
        values (mappings or gain models), validated."""
        data = self.model_dump()
        for key, value in groups.items():
            data[key.replace("_", "-")] = value.model_dump() if isinstance(value, BaseModel) else value
        return GainSet.model_validate(data)


class GainsFile(_Frozen):
    default: str
    sets: dict[str, GainSet]

    @model_validator(mode="after")
    def _default_exists(self) -> GainsFile:
        if self.default not in self.sets:
            raise ValueError(f"default gain set {self.default!r} is not one of {sorted(self.sets)}")
        return self


# ------------------------------------------------------------------------------------------ scenarios
class SpeedPoint(_Frozen):
    t: float = Field(ge=0)
    rpm: float = Field(ge=-12000, le=12000)
    ramp_s: float = Field(0.0, ge=0)  # 0 = step


class LoadPoint(_Frozen):
    t: float = Field(ge=0)
    nm: float = Field(ge=-600, le=600)
    ramp_s: float = Field(0.0, ge=0)


class GradePoint(_Frozen):
    t: float = Field(ge=0)
    pct: float = Field(ge=-40, le=40)
    ramp_s: float = Field(0.0, ge=0)


class ParamEvent(_Frozen):
    """A change of the plant's true parameters; the controller keeps its nominal values."""

    t: float = Field(ge=0)
    inertia_kgm2: float | None = Field(None, gt=0)
    rs_ohm: float | None = Field(None, gt=0)
    flux_wb: float | None = Field(None, gt=0)
    vdc_v: float | None = Field(None, gt=0)


class MetricWindows(_Frozen):
    """Which events the metrics look at; a metric whose event is absent is reported as null."""

    speed_step_t: float | None = None
    load_step_t: float | None = None
    observer_t: float | None = None
    steady_window_s: float = Field(0.2, gt=0)


BUS_FAULTS = ("drop", "delay", "corrupt-crc", "corrupt-payload", "repeat-counter", "skip-counter", "silence")
SENSOR_FAULTS = ("speed-offset", "speed-noise", "speed-stuck")


class FaultEvent(_Frozen):
    """A timed fault. Bus faults act on the frames the ``node`` sends (``plant`` or ``ctrl``), optionally only
    ``message``; sensor faults act on the plant's speed sensor. See README "Faults"."""

    t: float = Field(ge=0)
    kind: Literal["drop", "delay", "corrupt-crc", "corrupt-payload", "repeat-counter", "skip-counter",
                  "silence", "speed-offset", "speed-noise", "speed-stuck"]
    duration_s: float = Field(ge=1.0 / CAN_CYCLE_HZ, le=3600)  # at least one CAN cycle
    node: Literal["plant", "ctrl"] = "plant"
    message: str | None = None
    value: float | None = None  # drop: probability (default 1); delay: ms; offset/noise: rpm

    @model_validator(mode="after")
    def _value(self) -> FaultEvent:
        if self.kind in SENSOR_FAULTS and self.node != "plant":
            raise ValueError(f"{self.kind} is a plant sensor fault (node: plant)")
        if self.kind == "drop" and self.value is not None and not 0 < self.value <= 1:
            raise ValueError("drop: value is a probability in (0, 1]")
        if self.kind in ("delay", "speed-offset", "speed-noise") and self.value is None:
            raise ValueError(f"{self.kind} needs a value ({'ms' if self.kind == 'delay' else 'rpm'})")
        if self.kind == "delay" and self.value is not None and not 0 < self.value <= 1000:
            raise ValueError("delay: value is in ms, 0 < value <= 1000")
        return self


class Scenario(_Frozen):
    name: str
    description: str = ""
    duration_s: float = Field(ge=1.0 / CAN_CYCLE_HZ, le=3600)  # at least one CAN cycle
    load: str = "bench"  # a registered load model (hil.plant.loads): bench, vehicle, ...
    load_params: dict[str, float] = {}  # overrides of the load model's parameter group, by field name
    speed_ref: tuple[SpeedPoint, ...] = ()
    cycle: str | None = None  # a drive cycle (config/cycles/NAME.csv, or wltc): the VCU requests its speed
    cycle_preview_s: float = Field(0.0, ge=0, le=2)  # the driver robot looks this far ahead
    # the DC link: the traction battery (plant.yaml battery) or a stiff laboratory supply at inverter.vdc_v
    dc_source: Literal["battery", "supply"] = "supply"
    cycle_start_s: float = Field(0.0, ge=0, le=3600)  # an excerpt: the cycle from here, for duration_s
    load_torque: tuple[LoadPoint, ...] = ()
    grade: tuple[GradePoint, ...] = ()
    params: tuple[ParamEvent, ...] = ()
    faults: tuple[FaultEvent, ...] = ()
    metrics: MetricWindows = MetricWindows()
    paper_figure: str | None = None

    @model_validator(mode="after")
    def _consistent(self) -> Scenario:
        for key in ("speed_ref", "load_torque", "grade", "params", "faults"):
            times = [p.t for p in getattr(self, key)]
            if times != sorted(times):
                raise ValueError(f"{key}: events must be in time order")
            if times and times[-1] > self.duration_s:
                raise ValueError(f"{key}: event at t={times[-1]} s is after duration_s={self.duration_s}")
        from hil.plant.loads import load_names  # the registry lives with the physics

        if not self.speed_ref and self.cycle is None:
            raise ValueError("speed_ref: a scenario needs speed references or a cycle")
        if self.cycle is not None and (self.speed_ref or self.load != "vehicle"):
            raise ValueError("cycle: a drive cycle replaces speed_ref and needs load: vehicle")
        if self.cycle_start_s and self.cycle is None:
            raise ValueError("cycle_start_s: selects an excerpt of a drive cycle (needs cycle)")

        if self.load not in load_names():
            raise ValueError(f"load: unknown load model {self.load!r} (known: {', '.join(load_names())})")
        if self.load == "vehicle" and self.load_torque:
            raise ValueError("load_torque is for load: bench; a vehicle load comes from the road (grade)")
        if self.load == "bench" and self.grade:
            raise ValueError("grade needs load: vehicle")
        if self.dc_source == "battery" and any(e.vdc_v is not None for e in self.params):
            raise ValueError("params: a vdc_v event sets the laboratory supply; with dc_source: battery the "
                             "DC link is the battery's terminal voltage")
        return self


# -------------------------------------------------------------------------------------------- loading
def load_plant_config(path: Path | None = None) -> PlantConfig:
    return load_yaml_model(path or DEFAULT_PLANT_CONFIG, PlantConfig)


def load_gains(path: Path | None = None) -> GainsFile:
    return load_yaml_model(path or DEFAULT_GAINS_CONFIG, GainsFile)


def gain_set(name: str | None = None, path: Path | None = None) -> tuple[str, GainSet]:
    """Return (name, gains) of a named gain set; ``None`` picks the file's default."""
    gains = load_gains(path)
    chosen = name or gains.default
    if chosen not in gains.sets:
        raise ConfigError(f"unknown gain set {chosen!r} (known: {', '.join(sorted(gains.sets))})")
    return chosen, gains.sets[chosen]


def scenario_names() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a scenario by name (``paper-load-step``) or by path to a YAML file."""
    candidate = Path(name_or_path)
    if candidate.suffix in (".yaml", ".yml") or candidate.exists():
        path = candidate
    else:
        path = SCENARIO_DIR / f"{name_or_path}.yaml"
        if not path.exists():
            raise ConfigError(
                f"unknown scenario {str(name_or_path)!r} (known: {', '.join(scenario_names())})"
            )
    data = read_yaml(path)
    if isinstance(data, dict):
        data.setdefault("name", path.stem)
    scenario = _validate(path, Scenario, data)
    _check_fault_messages(path, scenario)
    return scenario


#: the DBC nodes whose frames each rig process sends (the plant also plays the rest-of-bus VCU)
NODE_SENDERS = {"plant": ("PLANT", "VCU"), "ctrl": ("CTRL",)}


def _check_fault_messages(path: Path, scenario: Scenario) -> None:
    """A fault on ``message`` must name a frame its ``node`` sends (per the DBC), else it would never act."""
    targeted = [(i, f) for i, f in enumerate(scenario.faults) if f.message is not None]
    if not targeted:
        return
    import cantools

    db = cantools.database.load_file(str(REPO_ROOT / "dbc" / "hil_ev.dbc"))
    senders = {m.name: set(m.senders) for m in db.messages}
    for i, fault in targeted:
        where = f"{_display(path)}: faults.{i}.message"
        if fault.kind in SENSOR_FAULTS:
            raise ConfigError(f"{where}: {fault.kind} is a sensor fault; message is only for bus faults")
        if fault.message not in senders:
            raise ConfigError(f"{where}: {fault.message!r} is not a message of the DBC "
                              f"(known: {', '.join(sorted(senders))})")
        own = sorted(n for n, s in senders.items() if s & set(NODE_SENDERS[fault.node]))
        if fault.message not in own:
            raise ConfigError(f"{where}: {fault.node} does not send {fault.message} "
                              f"(it sends: {', '.join(own)})")
