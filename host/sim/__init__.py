"""Simulation of the rig: the pneumatic plant (actuators + arm) and the two MetaMotionRL IMUs.

from host.sim.plant import PlantSim
from host.sim.imu import SimulatedImus
"""
