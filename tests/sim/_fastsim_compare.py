"""Helpers shared by the validation tests: a 1 Hz cycle through our physics and FASTSim 3."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from busenergy.sim.physics import drive_power, motor_inverter_loss_w
from busenergy.sim.vehicles import BusType

CYCLES = Path(__file__).resolve().parents[1] / "fixtures" / "public" / "bus_cycles"
"""ADVISOR bus cycles, byte copies with their licence (tests/fixtures/public/ORIGIN.md)."""


def load_cycle(name: str) -> tuple[np.ndarray, np.ndarray]:
    """(time_s, speed_m_s) of a bus cycle (SOURCES.md: ADVISOR cycles, 1 Hz)."""
    df = pd.read_csv(CYCLES / f"{name}.csv")
    return df["time_s"].to_numpy(float), df["speed_m_s"].to_numpy(float)


def ours_on_cycle(
    bus: BusType, time_s: np.ndarray, speed: np.ndarray, mass_kg: float, ambient_c: float = 20.0
) -> dict[str, float]:
    """Energies of our physics on a cycle, interval-based like FASTSim (kWh, km)."""
    dt = np.diff(time_s)
    v_mid = 0.5 * (speed[1:] + speed[:-1])
    acc = np.diff(speed) / dt
    dp = drive_power(bus, mass_kg, v_mid, acc, 0.0, ambient_c)
    pw = dp.wheel_power_w
    return {
        "distance_km": float((v_mid * dt).sum() / 1000.0),
        "wheel_pos_kwh": float((np.maximum(pw, 0) * dt).sum() / 3.6e6),
        "wheel_net_kwh": float((pw * dt).sum() / 3.6e6),
        "drive_kwh": float((dp.drive_power_w * dt).sum() / 3.6e6),
        "drive_pos_kwh": float((np.maximum(dp.drive_power_w, 0) * dt).sum() / 3.6e6),
        "drive_neg_kwh": float((np.minimum(dp.drive_power_w, 0) * dt).sum() / 3.6e6),
    }


FRACTIONS = np.array([0.0, 0.02, 0.04, 0.06, 0.08, 0.1, 0.2, 0.4, 0.6, 0.8, 1.0])


def our_efficiency_table(
    bus: BusType, time_s: np.ndarray, speed: np.ndarray, mass_kg: float, pmax_w: float
) -> np.ndarray:
    """Motor+inverter efficiency per |P_mech| / pmax bin, energy-weighted over the cycle.

    FASTSim's motor efficiency is a function of the power fraction only; this is the
    closest it gets to our torque/speed loss model on the same cycle.
    """
    d = bus.drivetrain
    dt = np.diff(time_s)
    v_mid = 0.5 * (speed[1:] + speed[:-1])
    dp = drive_power(bus, mass_kg, v_mid, np.diff(speed) / dt, 0.0, 20.0)
    p_motor = np.where(
        dp.wheel_power_w < 0,
        dp.regen_wheel_power_w * d.driveline_efficiency,
        dp.wheel_power_w / d.driveline_efficiency,
    )
    loss = dp.drive_power_w - p_motor
    frac = np.abs(p_motor) / pmax_w
    eff = np.empty(len(FRACTIONS))
    edges = np.concatenate(([0.0], 0.5 * (FRACTIONS[1:] + FRACTIONS[:-1]), [np.inf]))
    for i in range(len(FRACTIONS)):
        sel = (frac >= edges[i]) & (frac < edges[i + 1]) & (np.abs(p_motor) > 0)
        pm = np.abs(p_motor[sel]).sum()
        eff[i] = pm / (pm + loss[sel].sum()) if pm > 0 else np.nan
    # empty bins: nearest filled bin
    ok = np.isfinite(eff)
    eff = np.interp(FRACTIONS, FRACTIONS[ok], eff[ok])
    return np.asarray(np.clip(eff, 0.5, 0.99), dtype=float)


def fastsim_on_cycle(
    bus: BusType,
    time_s: np.ndarray,
    speed: np.ndarray,
    mass_kg: float,
    match_efficiency: bool = True,
) -> dict[str, float]:
    """FASTSim 3 with the bundled 2022 Renault Zoe BEV re-parameterised as our bus.

    ``match_efficiency``: the motor table from :func:`our_efficiency_table` (same cycle),
    else from our loss model at a fixed 8 m/s.
    """
    import fastsim as fs

    d = fs.Vehicle.from_resource("2022_Renault_Zoe_ZE50_R135.yaml").to_dict()
    c = bus.chassis
    n_wheels = 6
    d["name"] = f"busenergy {bus.name}"
    d["mass_kilograms"] = float(mass_kg)
    d["pwr_aux_base_watts"] = 0.0
    ch = d["chassis"]
    ch.update(
        drag_coef=c.drag_coefficient,
        frontal_area_square_meters=c.frontal_area_m2,
        wheel_rr_coef=c.rolling_resistance_20c,
        wheel_radius_meters=c.wheel_radius_m,
        num_wheels=n_wheels,
        glider_mass_kilograms=None,
        cargo_mass_kilograms=None,
        # equivalent rotating mass (factor - 1) m as wheel inertia: n J / r^2
        wheel_inertia_kilogram_square_meters=(c.rotating_mass_factor - 1.0)
        * mass_kg
        * c.wheel_radius_m**2
        / n_wheels,
        wheel_base_meters=bus.suspension.wheelbase_m,
        cg_height_meters=bus.suspension.cg_height_m,
        drive_axle_weight_frac=0.6,
    )
    bev = d["pt_type"]["BEV"]
    bev["res"]["pwr_out_max_watts"] = 1e6
    bev["res"]["energy_capacity_joules"] = bus.battery.capacity_kwh * 3.6e6
    bev["res"]["eff_interp"] = {"Constant": 1.0}
    bev["transmission"]["eff_interp"] = bus.drivetrain.driveline_efficiency
    # the ADVISOR cycles (diesel buses) ask for more than our peak power: give FASTSim headroom
    pmax = 2.5 * bus.drivetrain.motor_power_max_w
    em = bev["em"]
    em["pwr_out_max_watts"] = pmax
    # efficiency over output-power fraction from our loss model at 8 m/s
    frac = FRACTIONS
    if match_efficiency:
        eff = our_efficiency_table(bus, time_s, speed, mass_kg, pmax)
    else:
        omega = 8.0 / c.wheel_radius_m * bus.drivetrain.gear_ratio
        p = np.maximum(frac * pmax, 1.0)
        loss = motor_inverter_loss_w(bus.drivetrain, p / omega, omega, p)
        eff = np.clip(p / (p + loss), 0.5, 0.99)
    eff[0] = eff[1]  # no-load point: FASTSim looks small regeneration powers up near it
    em["eff_interp_achieved"]["data"]["grid"] = [frac.tolist()]
    em["eff_interp_achieved"]["data"]["values"] = eff.tolist()
    inp = frac / eff
    em["eff_interp_at_max_input"]["data"]["grid"] = [(inp / inp[-1]).tolist()]
    em["eff_interp_at_max_input"]["data"]["values"] = eff.tolist()
    veh = fs.Vehicle.from_dict(d)
    cyc = fs.Cycle.from_dict(
        {
            "time_seconds": time_s.tolist(),
            "speed_meters_per_second": speed.tolist(),
            "init_elev_meters": 0.0,
        }
    )
    sd = fs.SimDrive(veh, cyc)
    sd.walk()
    df = sd.to_dataframe()
    pw = df["veh.history.pwr_tractive_watts"].to_numpy()
    dtt = np.diff(df["cyc.time_seconds"].to_numpy(), prepend=0.0)
    pe = df["veh.pt_type.BEV.res.history.pwr_out_electrical_watts"].to_numpy()
    return {
        "distance_km": float(df["veh.history.dist_meters"].iloc[-1] / 1000.0),
        "wheel_pos_kwh": float((np.maximum(pw, 0) * dtt).sum() / 3.6e6),
        "wheel_net_kwh": float((pw * dtt).sum() / 3.6e6),
        "drive_kwh": float(
            df["veh.pt_type.BEV.res.history.energy_out_electrical_joules"].iloc[-1] / 3.6e6
        ),
        "drive_pos_kwh": float((np.maximum(pe, 0) * dtt).sum() / 3.6e6),
        "drive_neg_kwh": float((np.minimum(pe, 0) * dtt).sum() / 3.6e6),
        "cyc_met": bool(df["veh.history.cyc_met"].all()),
    }
