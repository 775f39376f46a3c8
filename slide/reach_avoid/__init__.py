"""Generic reach-avoid actor-critic solver (ISAACS-style) and its known-answer check game."""
from .game import ReachAvoidGame, validate_game
from .solver import (CheckpointError, ReachAvoidSolver, SolverConfig, append_jsonl,
                     benchmark_update_speed, gamma_at, reach_avoid_target, shape_margin)

__all__ = ["ReachAvoidGame", "validate_game", "ReachAvoidSolver", "SolverConfig", "CheckpointError",
           "reach_avoid_target", "shape_margin", "gamma_at", "append_jsonl", "benchmark_update_speed"]
