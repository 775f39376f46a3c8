"""Control-affine systems the model-based filters run on: the protocol, and shipped instances."""

from .base import ControlAffineSystem, SymbolicDynamics, SymbolicSystem, check_box

__all__ = ["ControlAffineSystem", "SymbolicDynamics", "SymbolicSystem", "check_box"]
