"""Generic reach-avoid actor-critic solver (ISAACS-style); its known-answer game (a double integrator with a grid
solution) is comparisons.bench.double_integrator."""

from .checkpoint import CheckpointError
from .config import SolverConfig, gamma_at
from .config_io import config_from_dict
from .game import ReachAvoidGame, validate_game
from .jsonl import append_jsonl
from .solver import ReachAvoidSolver
from .targets import reach_avoid_target, shape_margin

__all__ = [
    "ReachAvoidGame",
    "validate_game",
    "ReachAvoidSolver",
    "SolverConfig",
    "CheckpointError",
    "config_from_dict",
    "reach_avoid_target",
    "shape_margin",
    "gamma_at",
    "append_jsonl",
]
