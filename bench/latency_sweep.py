"""How the paper's PD loop tracks on the identified plant, against loop rate and measurement delay.

A lockstep simulation with no IMU, host or serial link: the board's own
fixed-point PD (device/pd.py) and channel map (device/channels.py) drive
the simulated plant (host/sim/plant.py) toward P4 (pi/4, pi/4) from the
plant's start pose, with the true angle delayed by a whole number of control
ticks. Prints the RMS and final joint errors over the second half of the
run. With the paper's gains a 1 deg error already saturates the output, so
the loop is sensitive to latency; the emulated rig has about two ticks of it
(IMU sample, host tick, board tick).

    python bench/latency_sweep.py [--rig FILE] [--seconds 4]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from device.channels import ChannelMap
from device.pd import PD
from host.link.configure import config_fields, wire_config
from host.rig import Rig, load_rig
from host.sim.plant import PlantSim


def simulate(rig: Rig, hz: int, delay_ticks: int, seconds: float, setpoint: tuple[float, float]):
    cfg = wire_config(dict(config_fields(rig), loop_hz=hz))
    plant = PlantSim.from_rig(rig)
    pds = [PD(), PD()]
    for j in range(2):
        pds[j].configure(
            cfg["kp"][j],
            cfg["kd"][j],
            hz,
            cfg["d_filter_ms"][j],
            cfg["rate_limit"][j],
            cfg["d_on_meas"][j],
        )
    cmap = ChannelMap()
    cmap.configure(cfg["act_kind"], cfg["act_a"], cfg["act_b"], cfg["max_duty"])
    sp = [round(s * 1e4) for s in setpoint]
    history = [plant.theta_rad]
    for j in range(2):
        pds[j].reset(sp[j], round(history[0][j] * 1e4))
    pump, vent = [0] * 4, [0] * 4
    sub = max(1, 1000 // hz)  # plant steps per tick (1 ms)
    errors = []
    n = int(seconds * hz)
    for k in range(n):
        meas = history[max(0, len(history) - 1 - delay_ticks)]
        u = [pds[j].step(sp[j], round(meas[j] * 1e4)) for j in range(2)]
        cmap.apply(u, 0b11, pump, vent)
        for _ in range(sub):
            plant.step(1.0 / hz / sub, [d / 1e4 for d in pump], [v / 1e4 for v in vent])
        history.append(plant.theta_rad)
        if k >= n // 2:
            errors.append(np.degrees(np.subtract(setpoint, plant.theta_rad)))
    e = np.asarray(errors)
    return np.sqrt(np.mean(e**2, axis=0)), e[-1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rig", help="rig TOML (default: the paper's rig)")
    ap.add_argument("--seconds", type=float, default=4.0)
    args = ap.parse_args()
    rig = load_rig(args.rig)
    target = (math.pi / 4, math.pi / 4)
    print(
        f"PD with the rig's gains toward P4 (pi/4, pi/4), {args.seconds:.0f} s, errors in deg (shoulder/elbow)"
    )
    print(f"{'loop Hz':>8s} {'delay (ticks)':>14s} {'RMS error':>16s} {'final error':>16s}")
    for hz, delay in (
        (1000, 0),
        (200, 0),
        (100, 0),
        (100, 1),
        (100, 2),
        (100, 3),
        (50, 0),
        (50, 1),
    ):
        rms, final = simulate(rig, hz, delay, args.seconds, target)
        print(f"{hz:8d} {delay:14d} {rms[0]:9.2f}/{rms[1]:6.2f} {final[0]:+9.2f}/{final[1]:+6.2f}")
    print("(the elbow's model settles at 43.7 deg at 100 %, so 45 deg leaves ~1.3 deg at best)")


if __name__ == "__main__":
    main()
