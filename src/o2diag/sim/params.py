"""Parameters of the simulated car, as dataclasses with physical defaults.

The defaults describe a 1.5 L turbocharged direct-injection (GDI) petrol car with a six-speed
manual gearbox and an upstream Bosch LSU 4.9 wideband sensor (DESIGN.md §1). Units are in square
brackets. Every dataclass is frozen; derive variants with :func:`dataclasses.replace`.
"""

from __future__ import annotations

from collections import namedtuple
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from o2diag.exceptions import ParameterError

__all__ = [
    "EcuParams",
    "EngineParams",
    "Environment",
    "SensorParams",
    "VehicleParams",
]


@dataclass(frozen=True)
class VehicleParams:
    """Road load and driveline.

    Attributes
    ----------
    mass : test mass with driver [kg]
    rotating_mass_factor : equivalent-mass factor of wheels and driveline [-]
    drag_area : aerodynamic drag coefficient times frontal area, C_d·A [m²]
    rolling_resistance : rolling-resistance coefficient [-]
    wheel_radius : dynamic wheel radius [m]
    gear_ratios : gearbox ratios, first to sixth [-]
    final_drive : final-drive ratio [-]
    driveline_efficiency : gearbox and final drive [-]
    accessory_torque : alternator, pumps, at the crankshaft [N·m]
    shift_time : clutch open during a gear change [s]
    upshift_speed_low, upshift_speed_high : upshift engine speed at no load / full load [rpm]
    downshift_speed_low, downshift_speed_high : downshift speed at no load / full load [rpm]
    declutch_speed : engine speed below which the driver opens the clutch when slowing [rpm]
    launch_speed : engine speed held while the clutch slips on a start [rpm]
    """

    mass: float = 1350.0
    rotating_mass_factor: float = 1.06
    drag_area: float = 0.66
    rolling_resistance: float = 0.011
    wheel_radius: float = 0.315
    gear_ratios: tuple[float, ...] = (3.62, 1.95, 1.28, 0.97, 0.76, 0.62)
    final_drive: float = 3.94
    driveline_efficiency: float = 0.92
    accessory_torque: float = 6.0
    shift_time: float = 0.6
    upshift_speed_low: float = 1900.0
    upshift_speed_high: float = 3600.0
    downshift_speed_low: float = 1050.0
    downshift_speed_high: float = 1800.0
    declutch_speed: float = 950.0
    launch_speed: float = 1250.0


@dataclass(frozen=True)
class EngineParams:
    """Mean-value engine: air path, fuel film, torque, exhaust, coolant.

    Attributes
    ----------
    displacement : swept volume of all cylinders [m³]
    n_cylinders : number of cylinders [-]
    manifold_volume : intake manifold and runners [m³]
    boost_volume : compressor outlet, intercooler, pipes up to the throttle [m³]
    throttle_area_max : effective throttle flow area, wide open [m²]
    throttle_area_min : smallest area the ECU commands [m²]
    throttle_area_overrun : area held in overrun, against deep manifold vacuum [m²]
    throttle_time_constant : throttle actuator [s]
    volumetric_efficiency_peak : peak of the volumetric-efficiency curve [-]
    boost_limit_speeds, boost_limit_pressures : full-load boost curve [rpm], [hPa abs]
    compressor_pressure_ratio_max : compressor limit (altitude) [-]
    turbo_time_constant : boost build-up at 30 g/s exhaust flow [s]
    indicated_efficiency : peak indicated efficiency [-]
    idle_spark_efficiency : efficiency factor of the idle torque reserve (retarded spark) [-]
    fuel_lhv : lower heating value of the fuel [J/kg]
    friction_mep : friction mean effective pressure at 0 rpm, per 1000 rpm, per (1000 rpm)² [Pa]
    film_fraction_warm, film_fraction_cold : x of the x-τ fuel film, warm / cold [-]
    film_time_constant_warm, film_time_constant_cold : τ of the fuel film at 1500 rpm [s]
    injector_bias : relative error of the delivered fuel mass (part-to-part; a drifted
        injector beyond that is a non-sensor fault) [-]
    exhaust_leak : air drawn into the exhaust upstream of the sensor, as a fraction of the
        exhaust mass flow at ``exhaust_leak_flow``; it grows as the flow falls (pulsation
        pumping), ∝ (reference / flow)^0.5, at most 4 × (a non-sensor fault) [-]
    exhaust_leak_flow : reference exhaust volume flow of ``exhaust_leak`` [m³/s]
    rail_pressure_min, rail_pressure_max : rail set-point range [bar]
    rail_time_constant : high-pressure pump and rail [s]
    combustion_delay : crank angle from the ECU's fuel calculation to the exhaust valve [°CA]
    exhaust_volume : exhaust volume from the valves to the sensor (plug flow) [m³]
    mixing_volume : well-stirred volume (turbine housing) before the sensor [m³]
    coolant_heat_capacity : engine and coolant [J/K]
    coolant_heat_fraction : share of the fuel power that heats the coolant [-]
    thermostat_temperature : thermostat opening [°C]
    """

    displacement: float = 1.498e-3
    n_cylinders: int = 4
    manifold_volume: float = 2.5e-3
    boost_volume: float = 3.0e-3
    throttle_area_max: float = 1.55e-3
    throttle_area_min: float = 4.0e-6
    throttle_area_overrun: float = 2.4e-5
    throttle_time_constant: float = 0.03
    volumetric_efficiency_peak: float = 0.93
    boost_limit_speeds: tuple[float, ...] = (1000.0, 1500.0, 1750.0, 2000.0, 4500.0, 5500.0,
                                             6500.0)
    boost_limit_pressures: tuple[float, ...] = (1250.0, 1700.0, 1850.0, 1900.0, 1900.0,
                                                1800.0, 1650.0)
    compressor_pressure_ratio_max: float = 2.3
    turbo_time_constant: float = 0.8
    indicated_efficiency: float = 0.385
    idle_spark_efficiency: float = 0.8
    fuel_lhv: float = 42.5e6
    friction_mep: tuple[float, float, float] = (0.85e5, 0.12e5, 0.06e5)
    film_fraction_warm: float = 0.12
    film_fraction_cold: float = 0.35
    film_time_constant_warm: float = 0.25
    film_time_constant_cold: float = 0.9
    injector_bias: float = 0.0
    exhaust_leak: float = 0.0
    exhaust_leak_flow: float = 0.04
    rail_pressure_min: float = 45.0
    rail_pressure_max: float = 200.0
    rail_time_constant: float = 0.15
    combustion_delay: float = 540.0
    exhaust_volume: float = 1.0e-3
    mixing_volume: float = 0.35e-3
    coolant_heat_capacity: float = 45e3
    coolant_heat_fraction: float = 0.30
    thermostat_temperature: float = 90.0

    def sample(self, random_state: int | np.random.Generator | None) -> EngineParams:
        """A production part: injector bias drawn with σ = 2 % (limited to ±5 %).

        Parameters
        ----------
        random_state : int or Generator, optional
            Seed of the draw.
        """
        rng = np.random.default_rng(random_state)
        return _replace(self, injector_bias=float(np.clip(rng.normal(0, 0.02), -0.05, 0.05)))


@dataclass(frozen=True)
class EcuParams:
    """Engine control: air-charge estimate, fuel-film compensation, λ control, fuel cut.

    Attributes
    ----------
    air_charge_error : amplitude of the ECU's smooth volumetric-efficiency map error [-]
    map_sensor_time_constant : manifold-pressure sensor [s]
    map_prediction : share of the MAP sensor lag that the ECU's prediction compensates [-]
    torque_rise_time, torque_fall_time : drivability filter on the torque request [s]
    film_fraction_factor, film_time_factor : ECU film model x̂ = f·x, τ̂ = f·τ (imperfect) [-]
    controller_gain : integral gain times the estimated loop delay, K_i·T_loop [-]
    controller_proportional : proportional gain [-]
    controller_ramp : integral rate limit times the loop delay; sets the limit cycle's
        amplitude [-]
    controller_limit : authority of the λ correction, ±[-]
    closed_loop_delay : closed loop starts this long after the sensor is ready [s]
    fuel_cut_speed_in, fuel_cut_speed_out : overrun fuel cut enabled above / ended below [rpm]
    fuel_cut_delay : overrun time before the injection stops [s]
    fuel_cut_ramp : the injection fades out over this long after the cut-off flag, and back in
        after its end (cylinders one after another); 0: all at once [s]
    purge_lambda, purge_time : open-loop rich set point after a fuel cut (catalyst purge) [-], [s]
    post_cut_lambda : closed loop resumes when the measured λ falls below this [-]
    post_cut_hold_max : longest closed-loop hold after a fuel cut [s]
    full_load_lambda : component-protection enrichment at full load, high speed [-]
    cold_start_enrichment : λ set-point reduction just after a cold start [-]
    sensor_light_off_warm, sensor_light_off_cold : sensor heating time after start [s]
    idle_speed : warm idle speed [rpm]
    idle_speed_cold_increase : extra idle speed at 20 °C coolant [rpm]
    active_test_amplitude : the active A/F test's set-point step: λ 1 ± this (0: the ECU
        runs no active test) [-]
    active_test_period : one lean and one rich half of the test's square wave [s]
    active_test_switches : set-point reversals of the test (its first step leaves λ 1 lean,
        the last returns to λ 1) [-]
    active_test_after : earliest start after the engine's [s]
    active_test_settle : the enable conditions hold this long in closed loop before the test
        starts [s]
    active_test_speed_min, active_test_speed_max : enable window of engine speed [rpm]
    active_test_load_min, active_test_load_max : enable window of the relative air charge
        (the ECU's air charge over a cylinder's fill at ambient pressure and 20 °C) [-]
    active_test_coolant_min : enable above this coolant temperature [°C]
    active_test_steady : enable while the ECU's air-charge estimate, filtered over 0.5 s,
        changes by at most this share per second: a held operating point [1/s]
    active_test_repeats : completed tests per trip (an aborted test, whose enable conditions
        broke, starts again when they hold) [-]
    active_test_attempts : starts per trip, aborted ones included [-]

    While the test runs, the λ controller keeps tracking: it compares the reading with the
    set point through the expected loop response (two lags of half the estimated loop delay
    each), so a healthy sensor's answer to a set-point step leaves its correction still,
    as production ECUs shape the set point before the controller.
    """

    air_charge_error: float = 0.02
    map_sensor_time_constant: float = 0.01
    map_prediction: float = 0.8
    torque_rise_time: float = 0.12
    torque_fall_time: float = 0.04
    film_fraction_factor: float = 0.5
    film_time_factor: float = 0.75
    controller_gain: float = 2.0
    controller_proportional: float = 0.1
    controller_ramp: float = 0.02
    controller_limit: float = 0.25
    closed_loop_delay: float = 2.0
    fuel_cut_speed_in: float = 1300.0
    fuel_cut_speed_out: float = 1050.0
    fuel_cut_delay: float = 0.8
    fuel_cut_ramp: float = 0.0
    purge_lambda: float = 0.93
    purge_time: float = 1.2
    post_cut_lambda: float = 1.05
    post_cut_hold_max: float = 3.0
    full_load_lambda: float = 0.88
    cold_start_enrichment: float = 0.07
    sensor_light_off_warm: float = 8.0
    sensor_light_off_cold: float = 20.0
    idle_speed: float = 780.0
    idle_speed_cold_increase: float = 300.0
    active_test_amplitude: float = 0.0
    active_test_period: float = 1.6
    active_test_switches: int = 10
    active_test_after: float = 60.0
    active_test_settle: float = 2.0
    active_test_speed_min: float = 1000.0
    active_test_speed_max: float = 4000.0
    active_test_load_min: float = 0.1
    active_test_load_max: float = 0.5
    active_test_coolant_min: float = 70.0
    active_test_steady: float = 0.3
    active_test_repeats: int = 1
    active_test_attempts: int = 3

    def with_active_test(self, amplitude: float = 0.03, period: float = 1.6,
                         switches: float = 10, after: float = 60.0) -> EcuParams:
        """The same ECU running an active A/F test: under its enable conditions the λ set
        point steps to 1 + ``amplitude``, then reverses ``switches`` times every half
        ``period``, then returns to 1 (Toyota's "active A/F control", Kia's six-pattern
        test).

        Parameters
        ----------
        amplitude : float
            Set-point step around λ 1, within (0, 0.2]. [-]
        period : float
            One lean and one rich half, at least 0.4 s. [s]
        switches : int
            Reversals, a whole number from 1 to 40. [-]
        after : float
            Earliest start after the engine's. [s]
        """
        if not 0.0 < amplitude <= 0.2 or period < 0.4 or not 1 <= switches <= 40 \
                or switches != int(switches) or after < 0.0:
            raise ParameterError(f"active test: amplitude {amplitude:g} must be within (0, "
                                 f"0.2], period {period:g} s at least 0.4 s, switches "
                                 f"{switches} within 1 … 40, after {after:g} s not negative")
        return _replace(self, active_test_amplitude=float(amplitude),
                        active_test_period=float(period), active_test_switches=int(switches),
                        active_test_after=float(after))

    def without_fuel_cut(self) -> EcuParams:
        """The same ECU with its overrun fuel cut-off disabled (DFCO off, as on many hobby
        ECUs): the engine keeps fuelling in overrun."""
        return _replace(self, fuel_cut_speed_in=1e9, fuel_cut_speed_out=1e9)  # never reached


@dataclass(frozen=True)
class SensorParams:
    """The upstream wideband sensor (Bosch LSU 4.9), healthy or aged.

    The sensor lag acts on the fuel/air equivalence ratio φ = 1/λ, the quantity that mixes
    linearly with gas mass and to which the pump current responds; around stoichiometry this
    is the first-order lag of thesis eq. 2.2 on λ.

    Attributes
    ----------
    tau_nominal : installed nominal time constant τ_nom, the reference of fault severity [s]
    tau0 : this part's time constant (part-to-part within ±25 % of τ_nom is healthy) [s]
    flow_exponent : τ scales with (reference flow / exhaust flow)^exponent (faster at high
        flow), limited to 0.7–1.3 × [-]
    reference_flow : exhaust volume flow where τ = τ0 [m³/s]
    offset : reading error at λ = 1 [-]
    gain_error : relative slope error of (λ − 1) [-]
    noise_std : white measurement noise [-]
    rich_limit, lean_limit : range clamp of the reading; fuel cut-off reaches the lean limit
        [-]
    disturbance_amplitude, disturbance_frequency : optional narrow-band disturbance on the
        reading (off by default; 2.45 Hz as the thesis found) [-], [Hz]
    aged_tau_factor : aged within specification, effective τ = factor·τ_nom (≤ 1.5) [-]
    aged_extra_delay : aged within specification, extra dead time (≤ 0.05 s) [s]
    lag_shape : the element's lag: 0 first order on φ (the pump current's), 1 first order on
        λ, 2 second order on φ (two cascaded lags of τ/2) [-]
    """

    tau_nominal: float = 0.075
    tau0: float = 0.075
    flow_exponent: float = 0.15
    reference_flow: float = 0.04
    offset: float = 0.0
    gain_error: float = 0.0
    noise_std: float = 0.003
    rich_limit: float = 0.65
    lean_limit: float = 2.0
    disturbance_amplitude: float = 0.0
    disturbance_frequency: float = 2.45
    aged_tau_factor: float = 1.0
    aged_extra_delay: float = 0.0
    lag_shape: int = 0

    def __post_init__(self) -> None:
        if self.lag_shape not in (0, 1, 2):
            raise ParameterError(f"sensor lag_shape {self.lag_shape}: expected 0 (first order "
                                 "on φ), 1 (on λ) or 2 (second order)")
        for name in ("tau_nominal", "tau0"):
            if not getattr(self, name) > 0:
                raise ParameterError(f"sensor {name} = {getattr(self, name)} s must be positive")
        if not 0 < self.rich_limit < 1 < self.lean_limit:
            raise ParameterError(f"sensor clamp [{self.rich_limit}, {self.lean_limit}] must "
                                 "enclose λ = 1")
        if self.aged_tau_factor < 1 or self.aged_extra_delay < 0:
            raise ParameterError("aged_tau_factor must be ≥ 1 and aged_extra_delay ≥ 0")

    def sample(self, random_state: int | np.random.Generator | None) -> SensorParams:
        """A healthy production part: τ0 uniform within ±25 % of τ_nom, offset σ = 0.004,
        gain error σ = 2 %.

        Parameters
        ----------
        random_state : int or Generator, optional
            Seed of the draw.
        """
        rng = np.random.default_rng(random_state)
        return _replace(
            self,
            tau0=float(self.tau_nominal * rng.uniform(0.75, 1.25)),
            offset=float(np.clip(rng.normal(0, 0.004), -0.01, 0.01)),
            gain_error=float(np.clip(rng.normal(0, 0.02), -0.05, 0.05)),
        )


@dataclass(frozen=True)
class Environment:
    """Ambient conditions and the start.

    Attributes
    ----------
    ambient_temperature : [°C]
    ambient_pressure : barometric pressure; None computes it from ``altitude`` [hPa]
    altitude : above sea level, used when ``ambient_pressure`` is None [m]
    start : ``"warm"`` (coolant at the thermostat) or ``"cold"`` (coolant at ambient)
    """

    ambient_temperature: float = 20.0
    ambient_pressure: float | None = None
    altitude: float = 0.0
    start: str = "warm"

    def __post_init__(self) -> None:
        if self.start not in ("warm", "cold"):
            raise ParameterError(f"start {self.start!r} must be 'warm' or 'cold'")
        if not -40 <= self.ambient_temperature <= 55:
            raise ParameterError(f"ambient temperature {self.ambient_temperature} °C outside "
                                 "-40 … 55 °C")
        if not -500 <= self.altitude <= 5000:
            raise ParameterError(f"altitude {self.altitude} m outside -500 … 5000 m")
        p = self.pressure
        if not 500 <= p <= 1100:
            raise ParameterError(f"ambient pressure {p} hPa outside 500 … 1100 hPa")

    @property
    def pressure(self) -> float:
        """Barometric pressure (International Standard Atmosphere from altitude). [hPa]"""
        if self.ambient_pressure is not None:
            return float(self.ambient_pressure)
        return 1013.25 * (1.0 - 2.25577e-5 * self.altitude) ** 5.25588


def parse_active_test(text: str) -> dict[str, float]:
    """Parse ``"amplitude[:period[:switches[:after]]]"`` (as in ``--active-test 0.03:1.6:10``)
    into the keywords of :meth:`EcuParams.with_active_test`.

    Parameters
    ----------
    text : str
        The set-point step around λ 1 [-], one lean and one rich half [s], reversals [-],
        earliest start [s]; omitted ones keep their defaults.

    Examples
    --------
    >>> parse_active_test("0.03:2:6")
    {'amplitude': 0.03, 'period': 2.0, 'switches': 6}
    """
    names = ("amplitude", "period", "switches", "after")
    parts = [p.strip() for p in text.split(":")]
    if not 1 <= len(parts) <= 4 or not all(parts):
        raise ParameterError(f"active test {text!r} must read AMPLITUDE[:PERIOD[:SWITCHES"
                             "[:AFTER]]], e.g. 0.03:1.6:10")
    out: dict[str, float] = {}
    for name, value in zip(names, parts, strict=False):
        try:
            out[name] = int(value) if name == "switches" else float(value)
        except ValueError:
            raise ParameterError(f"active test {text!r}: {name} {value!r} is not a "
                                 f"{'whole ' if name == 'switches' else ''}number") from None
    EcuParams().with_active_test(**out)  # refuses values outside the test's ranges
    return out


# --- conversion to numba-friendly named tuples ---------------------------------------------
def _scalar_fields(cls: type) -> list[str]:
    return [f.name for f in fields(cls) if f.type in ("float", "int")]


def _kernel_type(cls: type, typename: str) -> Any:
    # created at module level under its own name, so numba's on-disk cache can pickle it
    return namedtuple(typename, _scalar_fields(cls), module=__name__)


_VehicleK = _kernel_type(VehicleParams, "_VehicleK")
_EngineK = _kernel_type(EngineParams, "_EngineK")
_EcuK = _kernel_type(EcuParams, "_EcuK")
_SensorK = _kernel_type(SensorParams, "_SensorK")
_KERNEL_TYPES: dict[type, Any] = {VehicleParams: _VehicleK, EngineParams: _EngineK,
                                  EcuParams: _EcuK, SensorParams: _SensorK}


def as_kernel_tuple(params: Any) -> Any:
    """Scalar fields of a parameter dataclass as a namedtuple of floats (for numba kernels).

    Tuple-valued fields (curves) are left out; kernels receive those as arrays.
    """
    kind = _KERNEL_TYPES[type(params)]
    return kind(*[float(getattr(params, n)) for n in kind._fields])


def _replace(obj: Any, **changes: Any) -> Any:
    from dataclasses import replace

    return replace(obj, **changes)


def params_dict(obj: Any) -> dict[str, Any]:
    """A parameter dataclass as a JSON-friendly dict (tuples become lists)."""
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(obj).items()}
