"""Control-affine systems the model-based filters run on: the protocol, and shipped instances."""

from .arm_pair import DISTANCE_INDEX_K, ArmDistanceBarrier, ArmIndexBarrier, ArmPairIndex, ArmPairSystem
from .base import ControlAffineSystem, SymbolicDynamics, SymbolicSystem, check_box
from .double_integrator import DoubleIntegrator
from .obstacles import CircularObstacles
from .unicycle import Unicycle

__all__ = [
    "ControlAffineSystem",
    "SymbolicDynamics",
    "SymbolicSystem",
    "check_box",
    "CircularObstacles",
    "DoubleIntegrator",
    "Unicycle",
    "ArmPairSystem",
    "ArmPairIndex",
    "ArmIndexBarrier",
    "ArmDistanceBarrier",
    "DISTANCE_INDEX_K",
]
