"""The compiled time loop: engine, ECU, exhaust transport and sensor, step by step.

Sequential by nature (the λ controller acts on the *measured* sensor signal, so a faulty sensor
changes the loop as in a car), hence one numba kernel. The physics lives in
:mod:`o2diag.sim.engine` and :mod:`o2diag.sim.sensor`; this module wires it together.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from o2diag.conventions import STOICHIOMETRIC_AFR as AFR
from o2diag.sim.engine import (
    R_AIR,
    boost_limit,
    cylinder_charge,
    delayed_value,
    exhaust_temperature,
    film_parameters,
    flow_function,
    friction_torque,
    indicated_efficiency,
    throttle_flow,
    volumetric_efficiency,
)
from o2diag.sim.sensor import apply_delay_fault, lag_step, reading, sensor_time_constants

#: Output columns of :func:`run_kernel`, in order, with units.
OUTPUTS = (
    ("engine_speed", "rpm"), ("torque", "N*m"), ("air_mass", "mg/stroke"),
    ("fuel_mass", "mg/stroke"), ("maf", "kg/h"), ("rail_pressure", "bar"),
    ("manifold_pressure", "hPa"), ("manifold_temperature", "degC"), ("throttle", "%"),
    ("lambda_controller", "-"), ("lambda_sensor", "-"), ("coolant_temperature", "degC"),
    ("lambda_setpoint", "-"), ("closed_loop_active", "-"), ("fuel_cut", "-"),
    ("sensor_ready", "-"), ("boost_pressure", "hPa"), ("air_mass_cylinder", "mg/stroke"),
    ("lambda_engine_out", "-"), ("lambda_at_sensor", "-"),
)
_N_OUT = len(OUTPUTS)
#: Largest value of the true-λ channels (fuel cut-off is λ → ∞). [-]
TRUE_LAMBDA_MAX = 10.0


@njit(cache=True)
def _clip(x: float, lo: float, hi: float) -> float:
    return min(max(x, lo), hi)


@njit(cache=True)
def _decay(dt: float, tau: float) -> float:
    return 1.0 - math.exp(-dt / tau)


@njit(cache=True)
def run_kernel(t, n_drive, torque_req, gear, fuel_trim, noise, E, C, S,  # type: ignore[no-untyped-def]
               fmep, boost_speeds, boost_pressures, ambient, fault, ecu_phase, log_every):
    """Simulate every step; returns an array (len(OUTPUTS), n_logged) holding every
    ``log_every``-th step.

    ``ambient`` = (pressure [Pa], temperature [°C], coolant at start [°C]);
    ``fault`` = (code, severity, onset [s]); ``noise`` (n_steps, 5) standard normals for the
    λ reading, MAF, MAP, rail pressure and torque; ``ecu_phase`` two phases of the ECU's
    air-charge map error.
    """
    n_steps = t.size
    dt = t[1] - t[0]
    out = np.empty((_N_OUT, (n_steps - 1) // log_every + 1))
    p_amb, t_amb, coolant = ambient[0], ambient[1], ambient[2]
    code = int(fault[0])
    severity = fault[1]
    onset = fault[2]
    vd = E.displacement
    ncyl = E.n_cylinders
    t_amb_k = t_amb + 273.15
    light_off = C.sensor_light_off_warm if coolant > 60.0 else C.sensor_light_off_cold
    cold_start = _clip((40.0 - coolant) / 40.0, 0.0, 1.0)

    theta = np.zeros(n_steps)
    volume = np.zeros(n_steps)
    phi_eo_hist = np.ones(n_steps)
    phi_ev_hist = np.ones(n_steps)
    phi_s_hist = np.ones(n_steps)
    j1 = 0
    j2 = 0
    j3 = 0
    j4 = 0

    n = max(n_drive[0], C.idle_speed)
    p_up = p_amb
    p_man = 0.35 * p_amb
    map_meas = p_man
    area = 4.0 * E.throttle_area_min
    t_man = t_amb + 8.0
    film = 0.0
    film_est = 0.0
    integral = 0.0
    factor = 1.0
    p_rail = E.rail_pressure_min
    phi_mix = 1.0
    phi_s = 1.0
    phi_s1 = 1.0
    lam_el = 1.0
    cut_share = 0.0
    maf_s = 0.0
    m_air_est = 120e-6
    m_exh = 0.005
    cut = False
    overrun = 0.0
    purge_left = 0.0
    hold = False
    since_exit = 0.0
    # active A/F test: the time it has run (0: not running), how long its enable conditions
    # have held, the tests completed; the controller's shaped set point (two lags)
    test_clock = 0.0
    test_ready = 0.0
    tests_done = 0.0
    tests_started = 0.0
    closed = False
    shaped = C.active_test_amplitude > 0.0
    lam_ref1 = 1.0
    lam_ref = 1.0
    fill_ref = p_amb * vd / ncyl / (R_AIR * 293.15)
    charge_prev = 0.0
    charge_rate = 0.0
    a_rate = _decay(dt, 0.5)

    a_speed = _decay(dt, 0.08)
    a_throttle = _decay(dt, E.throttle_time_constant)
    a_tman = _decay(dt, 8.0)
    a_maf = _decay(dt, 0.012)
    a_map = _decay(dt, C.map_sensor_time_constant)
    a_rail = _decay(dt, E.rail_time_constant)
    a_blowoff = _decay(dt, 0.1)
    a_rise = _decay(dt, C.torque_rise_time)
    a_fall = _decay(dt, C.torque_fall_time)
    request = torque_req[0]

    for k in range(n_steps):
        tk = t[k]
        # --- engine speed: idle control with the clutch open, else the driveline ----------------
        warmth = _clip((90.0 - coolant) / 70.0, 0.0, 1.0)
        idle = C.idle_speed + C.idle_speed_cold_increase * warmth
        # n_drive carries the idle-control error: with the clutch open it moves the idle speed
        target = idle + (n_drive[k] - C.idle_speed) if gear[k] == 0 \
            else max(n_drive[k], 0.85 * idle)
        n += (target - n) * a_speed
        f_cyc = n / 120.0
        p_exh = 1.02 * p_amb + 1.2e6 * m_exh * m_exh

        # --- overrun fuel cut-off ---------------------------------------------------------------
        released = torque_req[k] < 0.0
        step = torque_req[k] - request
        request += step * (a_rise if step > 0.0 else a_fall)  # drivability filter
        if cut:
            if (not released) or n < C.fuel_cut_speed_out or gear[k] == 0:
                cut = False
                purge_left = C.purge_time
                hold = True
                since_exit = 0.0
        elif released and gear[k] > 0 and n > C.fuel_cut_speed_in:
            overrun += dt
            if overrun >= C.fuel_cut_delay:
                cut = True
        else:
            overrun = 0.0
        if cut:
            overrun = 0.0
        since_exit += dt

        # --- λ set point ------------------------------------------------------------------------
        lam_sp = 1.0
        if purge_left > 0.0:
            lam_sp = C.purge_lambda
            purge_left -= dt
        if cold_start > 0.0:
            lam_sp = min(lam_sp, 1.0 - C.cold_start_enrichment * cold_start * math.exp(-tk / 30.0))
        boost_max = min(boost_limit(n, boost_speeds, boost_pressures),
                        E.compressor_pressure_ratio_max * p_amb)
        if n > 3800.0:  # component protection at high speed and load
            full_charge = cylinder_charge(n, boost_max, t_man + 273.15, p_exh, vd, ncyl,
                                          E.volumetric_efficiency_peak)
            enrich = (1.0 - C.full_load_lambda) * _clip((n - 3800.0) / 1200.0, 0.0, 1.0) \
                * _clip((m_air_est / full_charge - 0.85) / 0.15, 0.0, 1.0)
            lam_sp = min(lam_sp, 1.0 - enrich)

        # --- active A/F test: the set point steps ±amplitude around λ 1 ------------------------
        testing = False
        if shaped:  # how fast the operating point moves: the ECU's air charge, filtered
            charge = charge_prev + (m_air_est - charge_prev) * a_rate if k else m_air_est
            charge_rate = abs(charge - charge_prev) / (dt * max(charge, 1e-9))
            charge_prev = charge
        if shaped and tests_done < C.active_test_repeats and (
                test_clock > 0.0 or tests_started < C.active_test_attempts):
            load = m_air_est / fill_ref
            enabled = (not released and not cut and gear[k] > 0
                       and charge_rate <= C.active_test_steady
                       and tk >= C.active_test_after and coolant >= C.active_test_coolant_min
                       and C.active_test_speed_min <= n <= C.active_test_speed_max
                       and C.active_test_load_min <= load <= C.active_test_load_max)
            if test_clock > 0.0:
                if enabled and closed:
                    half = int(test_clock / (0.5 * C.active_test_period))
                    if half > C.active_test_switches:  # back at λ 1: the test is complete
                        tests_done += 1.0
                        test_clock = 0.0
                        test_ready = 0.0
                    else:
                        testing = True
                        sign = 1.0 if half % 2 == 0 else -1.0
                        lam_sp = 1.0 + sign * C.active_test_amplitude
                        test_clock += dt
                else:  # the enable conditions broke: aborted, started again when they hold
                    test_clock = 0.0
                    test_ready = 0.0
            elif enabled and closed:
                test_ready += dt
                if test_ready >= C.active_test_settle:
                    tests_started += 1.0
                    testing = True
                    lam_sp = 1.0 + C.active_test_amplitude
                    test_clock = dt
            else:
                test_ready = 0.0

        # --- ECU: torque request → air-charge set point → throttle and boost --------------------
        t_man_k = t_man + 273.15
        fric = friction_torque(n, coolant, fmep[0], fmep[1], fmep[2], vd)
        reserve = E.idle_spark_efficiency if gear[k] == 0 else 1.0
        eps = C.air_charge_error * (0.6 * math.sin(2.0 * math.pi * n / 2300.0 + ecu_phase[0])
                                    + 0.4 * math.sin(2.0 * math.pi * map_meas / 45000.0
                                                     + ecu_phase[1]))
        p_amb_eff = p_amb - 2.5e5 * maf_s * maf_s
        if released or cut:
            area_cmd = E.throttle_area_overrun
            p_up_target = p_amb_eff
        else:
            pump = (p_exh - map_meas) * vd / (4.0 * math.pi)
            eta_i = indicated_efficiency(n, m_air_est, E.indicated_efficiency) * reserve
            w_needed = max(request + fric + pump, 1.0) * 4.0 * math.pi / ncyl
            m_air_sp = w_needed / (eta_i * E.fuel_lhv) * AFR * max(lam_sp, 1.0)
            eta_v_ecu = volumetric_efficiency(n, map_meas, p_exh,
                                              E.volumetric_efficiency_peak) * (1.0 + eps)
            p_sp = _clip(m_air_sp * R_AIR * t_man_k / (eta_v_ecu * vd / ncyl),
                         0.1 * p_amb, boost_max)
            p_up_target = min(p_sp + 8000.0, boost_max) if p_sp > 0.92 * p_amb else p_amb_eff
            flow_sp = eta_v_ecu * p_sp * vd * f_cyc / (R_AIR * t_man_k)
            flow_des = flow_sp + E.manifold_volume / (R_AIR * t_man_k) * (p_sp - map_meas) / 0.06
            ratio = p_sp / p_up
            if ratio > 0.985 or flow_des <= 0.0:
                area_cmd = E.throttle_area_max if ratio > 0.985 else E.throttle_area_min
            else:
                area_cmd = flow_des * math.sqrt(R_AIR * t_man_k) / (p_up * flow_function(ratio))
            area_cmd = _clip(area_cmd, E.throttle_area_min, E.throttle_area_max)
        area += (area_cmd - area) * a_throttle

        # --- air path physics -------------------------------------------------------------------
        p_up_target = max(p_up_target, p_amb_eff)
        if p_up_target < p_up:
            a_turbo = a_blowoff  # blow-off valve
        else:
            tau_turbo = E.turbo_time_constant * (0.03 / max(m_exh, 0.003)) ** 0.7
            a_turbo = _decay(dt, _clip(tau_turbo, 0.15, 3.0))
        p_up_new = p_up + (p_up_target - p_up) * a_turbo
        dp_up = p_up_new - p_up
        p_up = p_up_new
        rise = t_amb_k * ((p_up / p_amb) ** 0.2857 - 1.0) / 0.72
        t_man += (t_amb + 8.0 + 0.35 * max(rise, 0.0) - t_man) * a_tman
        t_man_k = t_man + 273.15
        m_thr, dm_dp = throttle_flow(area, p_up, p_man, t_man_k)
        c_cyl = volumetric_efficiency(n, p_man, p_exh, E.volumetric_efficiency_peak) \
            * vd * f_cyc / (R_AIR * t_man_k)
        k_man = R_AIR * t_man_k / E.manifold_volume
        p_man += dt * k_man * (m_thr - c_cyl * p_man) / (1.0 - dt * k_man * (dm_dp - c_cyl))
        p_man = _clip(p_man, 2000.0, p_up)
        m_air = cylinder_charge(n, p_man, t_man_k, p_exh, vd, ncyl, E.volumetric_efficiency_peak)
        maf_true = m_thr + E.boost_volume / (R_AIR * t_man_k) * dp_up / dt
        maf_s += (maf_true - maf_s) * a_maf

        # --- ECU air-charge estimate (speed density on the measured MAP) ------------------------
        map_prev = map_meas
        map_meas += (p_man - map_meas) * a_map
        map_pred = map_meas + C.map_prediction * C.map_sensor_time_constant \
            * (map_meas - map_prev) / dt
        map_read = map_pred + 150.0 * noise[k, 2]
        eta_v_ecu = volumetric_efficiency(n, map_read, p_exh, E.volumetric_efficiency_peak)
        m_air_est = eta_v_ecu * (1.0 + eps) * map_read * vd / ncyl / (R_AIR * t_man_k)

        # --- fuel: ECU command with film compensation, true film --------------------------------
        x_true, tau_true = film_parameters(n, coolant, E.film_fraction_warm, E.film_fraction_cold,
                                           E.film_time_constant_warm, E.film_time_constant_cold)
        x_est = x_true * C.film_fraction_factor
        tau_est = tau_true * C.film_time_factor
        if C.fuel_cut_ramp > 0.0:  # cylinders drop out (and come back) one after another
            step_share = dt / C.fuel_cut_ramp
            cut_share = min(1.0, cut_share + step_share) if cut else max(0.0,
                                                                       cut_share - step_share)
        else:
            cut_share = 1.0 if cut else 0.0
        if cut_share >= 1.0:
            m_inj = 0.0
        else:
            m_des = m_air_est / (AFR * lam_sp) * factor * fuel_trim[k]
            m_inj = max((m_des - film_est / (tau_est * f_cyc)) / (1.0 - x_est), 0.0)
            m_inj *= 1.0 - cut_share
        film_est += dt * (x_est * m_inj * f_cyc - film_est / tau_est)
        m_inj_true = m_inj * (1.0 + E.injector_bias)
        m_fuel = (1.0 - x_true) * m_inj_true + film / (tau_true * f_cyc)
        film += dt * (x_true * m_inj_true * f_cyc - film / tau_true)
        phi_eo = m_fuel * AFR / m_air

        # --- torque -----------------------------------------------------------------------------
        eta_i = indicated_efficiency(n, m_air, E.indicated_efficiency) * reserve
        work = eta_i * E.fuel_lhv * min(m_fuel, m_air / AFR)
        torque = ncyl * work / (4.0 * math.pi) - fric - (p_exh - p_man) * vd / (4.0 * math.pi)

        # --- exhaust: combustion delay (crank angle), plug flow, mixing -------------------------
        if k > 0:
            theta[k] = theta[k - 1] + 6.0 * n * dt
        phi_eo_hist[k] = phi_eo
        phi_ev, j1 = delayed_value(theta, phi_eo_hist, k, theta[k] - E.combustion_delay, j1)
        m_exh = c_cyl * p_man * (1.0 + phi_eo / AFR)
        flow = m_exh * R_AIR * exhaust_temperature(n, m_air) / p_exh
        if k > 0:
            volume[k] = volume[k - 1] + flow * dt
        phi_ev_hist[k] = phi_ev
        phi_tip, j2 = delayed_value(volume, phi_ev_hist, k, volume[k] - E.exhaust_volume, j2)
        if E.exhaust_leak > 0.0:  # leak air dilutes φ upstream of the sensor
            phi_tip /= 1.0 + E.exhaust_leak * min(4.0, (E.exhaust_leak_flow
                                                        / max(flow, 1e-4)) ** 0.5)
        phi_mix += (phi_tip - phi_mix) * (1.0 - math.exp(-dt * flow / E.mixing_volume))

        # --- sensor element, faults, reading ----------------------------------------------------
        active = tk >= onset
        tau_lr, tau_rl = sensor_time_constants(S.tau0, S.tau_nominal, S.aged_tau_factor, code,
                                               severity, active)
        scale = _clip((S.reference_flow / flow) ** S.flow_exponent, 0.7, 1.3)
        if S.lag_shape == 1:  # first order on λ (the gas's λ capped at the air's)
            lam_el = lag_step(-lam_el, -1.0 / max(phi_mix, 1.0 / 30.0), tau_lr, tau_rl, scale,
                              dt)
            lam_el = -lam_el
            phi_s = 1.0 / lam_el
        elif S.lag_shape == 2:  # second order: two cascaded lags, half the time constant each
            phi_s1 = lag_step(phi_s1, phi_mix, 0.5 * tau_lr, 0.5 * tau_rl, scale, dt)
            phi_s = lag_step(phi_s, phi_s1, 0.5 * tau_lr, 0.5 * tau_rl, scale, dt)
        else:
            phi_s = lag_step(phi_s, phi_mix, tau_lr, tau_rl, scale, dt)
        phi_s_hist[k] = phi_s
        phi_a, j3 = delayed_value(t, phi_s_hist, k, tk - S.aged_extra_delay, j3)
        if 1 <= code <= 3 and active:
            phi_d, j4 = delayed_value(t, phi_s_hist, k, tk - S.aged_extra_delay - severity, j4)
            phi_out = apply_delay_fault(phi_a, phi_d, code)
        else:
            phi_out = phi_a
        wave = S.disturbance_amplitude * math.sin(2.0 * math.pi * S.disturbance_frequency * tk)
        ready = tk >= light_off
        lam_meas = reading(phi_out, S.offset, S.gain_error, S.noise_std * noise[k, 0] + wave,
                           S.rich_limit, S.lean_limit) if ready else 1.0

        # --- closed-loop λ control: PI, gain-scheduled on the loop delay, rate-limited ----------
        if hold and (lam_meas < C.post_cut_lambda or since_exit > C.post_cut_hold_max):
            hold = False
        closed = (ready and tk >= light_off + C.closed_loop_delay and not cut and not hold
                  and purge_left <= 0.0 and (lam_sp >= 0.98 or testing)
                  and fuel_trim[k] == 1.0)
        if closed:
            flow_est = c_cyl * map_meas * (1.0 + 1.0 / AFR)
            flow_est *= R_AIR * exhaust_temperature(n, m_air_est) / p_exh
            loop_delay = (E.combustion_delay / (6.0 * n) + E.exhaust_volume / flow_est
                          + E.mixing_volume / flow_est + S.tau_nominal)
            if shaped:  # the set point through the expected loop response
                a_ref = _decay(dt, 0.5 * loop_delay)
                lam_ref1 += (lam_sp - lam_ref1) * a_ref
                lam_ref += (lam_ref1 - lam_ref) * a_ref
            else:
                lam_ref = lam_sp
            err = lam_meas / lam_ref - 1.0
            lim_rate = C.controller_ramp / loop_delay
            integral += dt * _clip(C.controller_gain / loop_delay * err, -lim_rate, lim_rate)
            integral = _clip(integral, -C.controller_limit, C.controller_limit)
            factor = _clip(1.0 + C.controller_proportional * err + integral,
                           1.0 - C.controller_limit, 1.0 + C.controller_limit)
        else:
            factor = 1.0 + integral
            lam_ref1 = lam_sp
            lam_ref = lam_sp

        # --- rail pressure, coolant -------------------------------------------------------------
        rail_sp = _clip(E.rail_pressure_min + 150.0 * _clip(m_air_est / 700e-6, 0.0, 1.0)
                        + 25.0 * n / 6000.0, E.rail_pressure_min, E.rail_pressure_max)
        p_rail += (rail_sp - p_rail) * a_rail
        heat = E.coolant_heat_fraction * m_fuel * ncyl * f_cyc * E.fuel_lhv
        loss = 20.0 * (coolant - t_amb)
        if coolant > E.thermostat_temperature:
            loss += 5000.0 * (coolant - E.thermostat_temperature)
        coolant += dt * (heat - loss) / E.coolant_heat_capacity

        # --- log --------------------------------------------------------------------------------
        if k % log_every:
            continue
        j = k // log_every
        out[0, j] = n
        out[1, j] = torque + 0.8 * noise[k, 4]
        out[2, j] = m_air_est * 1e6
        out[3, j] = m_inj * 1e6
        out[4, j] = max(maf_s * (1.0 + 0.01 * noise[k, 1]), 0.0) * 3600.0
        out[5, j] = p_rail + 1.0 * noise[k, 3]
        out[6, j] = map_read / 100.0
        out[7, j] = t_man
        span = E.throttle_area_max - E.throttle_area_min
        out[8, j] = 100.0 * 2.0 / math.pi * math.acos(
            _clip(1.0 - (area - E.throttle_area_min) / span, -1.0, 1.0))
        out[9, j] = factor
        out[10, j] = lam_meas
        out[11, j] = coolant
        out[12, j] = lam_sp
        out[13, j] = 1.0 if closed else 0.0
        out[14, j] = 1.0 if cut else 0.0
        out[15, j] = 1.0 if ready else 0.0
        out[16, j] = p_up / 100.0
        out[17, j] = m_air * 1e6
        out[18, j] = min(1.0 / max(phi_eo, 1e-9), TRUE_LAMBDA_MAX)
        out[19, j] = min(1.0 / max(phi_mix, 1e-9), TRUE_LAMBDA_MAX)
    return out
