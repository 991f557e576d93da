"""Validation of the physics against FASTSim 3 and published e-bus consumption.

Cycles: ADVISOR bus cycles in tests/fixtures/public/bus_cycles (ORIGIN.md there).
FASTSim 3.1.0 (NREL, PyPI) has no bus among its bundled vehicles; we take its
``2022_Renault_Zoe_ZE50_R135.yaml`` BEV and override mass, C_d, A_f, f_r, wheel radius,
wheel inertia (= our rotating-mass factor), driveline efficiency and the motor efficiency
table. FASTSim's motor efficiency is a function of the power fraction only; we give it our
loss model's energy-weighted efficiency per power bin on the same cycle
(``our_efficiency_table``), and compare against our model with FASTSim's regeneration
(no low-speed fade, no regen power limit below the motor peak).
"""

from __future__ import annotations

import dataclasses

import pytest
from _fastsim_compare import fastsim_on_cycle, load_cycle, ours_on_cycle

from busenergy.sim import simulate_trip
from busenergy.sim.vehicles import BUS_TYPES

CYCLES = ("CYC_MANHATTAN", "CYC_NurembergR36", "CYC_UKBUS6")


def _fastsim_like(bus):
    """Our bus with FASTSim's regeneration: no fade-out, regen up to the motor's power."""
    return dataclasses.replace(
        bus,
        drivetrain=dataclasses.replace(
            bus.drivetrain,
            regen_fade_start_m_s=0.0,
            regen_fade_end_m_s=0.1,
            regen_power_max_w=1.2 * bus.drivetrain.motor_power_max_w,
        ),
    )


@pytest.mark.parametrize("bus_name", ["12m", "18m"])
@pytest.mark.parametrize("cycle", CYCLES)
def test_against_fastsim3(cycle, bus_name):
    pytest.importorskip("fastsim")
    t, v = load_cycle(cycle)
    bus = _fastsim_like(BUS_TYPES[bus_name])
    mass = bus.chassis.unladen_mass_kg + 75.0 + 25 * 75.0
    ours = ours_on_cycle(bus, t, v, mass)
    fs = fastsim_on_cycle(bus, t, v, mass)
    assert fs["cyc_met"]
    # road load (mass, f_r, C_d A, inertia): the same physics, agree within 1 %
    assert ours["wheel_pos_kwh"] == pytest.approx(fs["wheel_pos_kwh"], rel=0.01)
    assert ours["wheel_net_kwh"] == pytest.approx(fs["wheel_net_kwh"], rel=0.01)
    # electrical traction energy while motoring: within 3 %
    assert ours["drive_pos_kwh"] == pytest.approx(fs["drive_pos_kwh"], rel=0.03)
    # net drive (battery, no aux) energy: within 12 % (measured 4-9 %: our regeneration
    # efficiency depends on torque and speed, FASTSim's on the power fraction only)
    assert ours["drive_kwh"] == pytest.approx(fs["drive_kwh"], rel=0.12)
    print(
        f"{cycle} {bus_name}: drive ours {ours['drive_kwh']:.2f} kWh, FASTSim "
        f"{fs['drive_kwh']:.2f} kWh ({ours['drive_kwh'] / fs['drive_kwh'] - 1:+.1%})"
    )


@pytest.mark.parametrize("cycle", CYCLES)
def test_cycle_consumption_in_published_range(cycle):
    """12 m e-bus, 25 passengers, 20 degC, real regeneration limits, plus a mild-weather
    auxiliary load of 6 kW: drive + aux within 0.6-1.6 kWh/km.

    Published: 0.78 kWh/km average with trip values spreading over more than 1 kWh/km
    (six e-buses on three routes in southern Finland, 2016-2017; Vepsäläinen et al.,
    "Energy Uncertainty Analysis of Electric Buses", Energies 11 (2018) 3267, abstract).
    The upper bound allows for congested cycles (the Manhattan cycle averages 11 km/h).
    """
    t, v = load_cycle(cycle)
    bus = BUS_TYPES["12m"]
    ours = ours_on_cycle(bus, t, v, bus.chassis.unladen_mass_kg + 75.0 + 25 * 75.0)
    aux_kwh = 6.0 * (t[-1] - t[0]) / 3600.0
    kwh_km = (ours["drive_kwh"] + aux_kwh) / ours["distance_km"]
    print(
        f"{cycle}: 12 m {kwh_km:.2f} kWh/km (drive {ours['drive_kwh'] / ours['distance_km']:.2f})"
    )
    assert 0.6 <= kwh_km <= 1.6


def test_simulated_trip_consumption_and_temperature_effect(route_pair):
    """A whole simulated trip: 12 m at 10 degC in the published 0.7-1.6 kWh/km; the
    articulated bus uses 1.2-1.8 times as much; -5 degC costs more than 20 degC."""
    geom = route_pair[0]
    km = geom.length_m / 1000.0
    t12 = simulate_trip(geom, "12m", ambient_c=10.0, seed=4)
    t18 = simulate_trip(geom, "18m", ambient_c=10.0, seed=4)
    e12 = t12.energy_kwh() / km
    e18 = t18.energy_kwh() / km
    assert 0.7 <= e12 <= 1.6
    assert 1.2 <= e18 / e12 <= 1.8
    cold = simulate_trip(geom, "18m", ambient_c=-5.0, seed=4).energy_kwh()
    warm = simulate_trip(geom, "18m", ambient_c=20.0, seed=4).energy_kwh()
    assert cold > 1.15 * warm
    print(f"12m {e12:.2f}, 18m {e18:.2f} kWh/km; 18m -5C {cold / km:.2f} vs 20C {warm / km:.2f}")
