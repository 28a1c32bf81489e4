"""The car: parameters (`params`) and the dynamic single-track model (`dynamics`)."""

from gtsjax.vehicle.dynamics import CarState, forces, substep
from gtsjax.vehicle.params import G, RHO_AIR, VehicleParams, audi_tt_cup

__all__ = ["CarState", "forces", "substep", "G", "RHO_AIR", "VehicleParams", "audi_tt_cup"]
