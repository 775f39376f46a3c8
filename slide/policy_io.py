"""Loading a trained policy: its folder's meta.json, checksum and scene, its game, and its solver.

Deployment and evaluation import this, not the trainer (`slide.train_policy` imports it). A
policy folder holds `policy.pt` (a policy export, see slide.reach_avoid.checkpoint) and
`meta.json` (how it was trained, including the SHA-256 of policy.pt, which `load_policy`
verifies). Errors are one line naming the file and the command that regenerates it: a missing
policy.pt is a FileNotFoundError, unusable content (empty, truncated, altered, the wrong JSON, a
missing part, non-finite weights, another method's policy) a `slide.io.ArtifactError`.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from .casadi_batch import compile_allowed
from .config import ADDED_OPTIONS, SceneConfig
from .data import config_differences
from .games import ArmGame
from .io import ArtifactError, read_json
from .paths import policy_dir, where
from .reach_avoid.checkpoint import CheckpointError
from .reach_avoid.solver import ReachAvoidSolver

__all__ = [
    "POLICY_METHODS",
    "check_method",
    "make_game",
    "train_command",
    "load_policy",
    "policy_meta",
    "check_policy_scene",
    "check_policy_method",
    "file_sha256",
    "verify_checksum",
]

POLICY_METHODS = ("robust-ra", "marginal-ra", "slide")


def check_method(method: str) -> str:
    if method not in POLICY_METHODS:
        raise ValueError(f"unknown policy method {method!r}; choose from {', '.join(POLICY_METHODS)}")
    return method


def train_command(method: str) -> str:
    """The command that trains a method's policy with its default settings."""
    return f"slide train-policy --method {method}"


def make_game(
    method: str,
    training: bool = False,
    scene_config: SceneConfig | None = None,
    predictor_dir: str | os.PathLike | None = None,
    failure_buffer: float = 0.0,
) -> ArmGame:
    """The game each method is trained on, on `scene_config` (default: the default scene), its
    predictor from `predictor_dir` (default: the shipped ones); `training` compiles the scene step
    and SLIDE's nominal plan to C (unless SLIDE_NO_COMPILE=1; about 10 s each), which pays off over
    a training run but not a test."""
    check_method(method)
    scene_config = scene_config or SceneConfig()
    jit = training and compile_allowed()
    if method == "robust-ra":
        return ArmGame(scene_config, failure_buffer=failure_buffer, jit=jit)
    from .belief_games import BeliefGame  # Marginal-RA and SLIDE need the trained predictors

    return BeliefGame.for_method(method, predictor_dir, jit, scene_config, failure_buffer)  # None: the shipped ones


def file_sha256(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _regenerate(method: str, meta: dict) -> str:
    return f"regenerate it with `{meta.get('command') or train_command(method)}`"


def verify_checksum(folder: Path, method: str, meta: dict) -> None:
    """Refuse a policy.pt whose SHA-256 is not the one its meta.json records (none recorded: unchecked)."""
    want = meta.get("policy_sha256")
    path = folder / "policy.pt"
    if want is None:
        return
    got = file_sha256(path)
    if got != want:
        raise ArtifactError(
            f"{path} does not match its meta.json (sha256 {got[:12]}..., recorded "
            f"{want[:12]}...; changed or cut short): {_regenerate(method, meta)}"
        )


def policy_meta(folder: Path) -> dict:
    """The policy's meta.json ({} for a bare export without one); an ArtifactError naming the file
    where it is empty, not JSON, not an object, or holds a `config`, `config.game`, `method` or
    `policy_sha256` of the wrong type."""
    meta = Path(folder) / "meta.json"
    if not meta.is_file():
        return {}
    how = "restore it from the repository or re-export the policy"
    try:
        rec = read_json(meta, "policy meta")
    except ArtifactError as e:
        raise ArtifactError(f"{e}; {how}") from None
    want = {"config": dict, "method": str, "policy_sha256": str, "command": str}
    wrong = [k for k, kind in want.items() if k in rec and not isinstance(rec[k], kind)]
    if "game" in (rec.get("config") or {}) and not isinstance(rec["config"]["game"], dict):
        wrong.append("config.game")
    if wrong:
        raise ArtifactError(f"policy meta {meta}: {', '.join(wrong)} of the wrong type; {how}")
    return rec


def check_policy_method(meta: dict, folder: Path, method: str) -> None:
    """Refuse a policy whose meta.json records another method than the one it is loaded for."""
    saved = meta.get("method")
    if saved is not None and saved != method:
        raise ArtifactError(
            f"{Path(folder) / 'meta.json'} records a {saved} policy, but it was loaded as {method}; "
            f"pass it as {saved}=DIR (e.g. --policy-dir {saved}={folder}) or give the {method} export"
        )


def check_policy_scene(recorded: dict, folder: Path, method: str, scene_config: SceneConfig) -> None:
    """Refuse a policy whose recorded game config names another scene than `scene_config`, naming
    the differences (a policy without a recorded scene, e.g. a bare run export, is not checked)."""
    saved = recorded.get("scene")
    if saved is None:
        return
    diff = config_differences(saved, scene_config.to_dict(), added=ADDED_OPTIONS)
    if diff:
        raise ValueError(
            f"{folder} holds a {method} policy trained on a different scene "
            f"({'; '.join(diff[:3])}{'; ...' if len(diff) > 3 else ''}); evaluate it on its "
            f"own scene (`slide evaluate --scene NAME`) or retrain with "
            f"`{train_command(method)}`"
        )


def _predictor_dir(folder: Path, meta: dict) -> Path | None:
    """Where a policy's belief game finds its predictors (see `load_policy`); None = the shipped ones."""
    beside = folder.parent / "predictors"
    if beside.is_dir():
        return beside
    trained = meta.get("predictor_dir")
    return Path(trained) if trained and Path(trained).is_dir() else None


def load_policy(
    method: str, directory: str | os.PathLike | None = None, scene_config: SceneConfig | None = None
) -> tuple[ReachAvoidSolver, ArmGame]:
    """The solver in `directory` (default: the shipped one) and its game on `scene_config`
    (default: the default scene), which must be the scene its meta.json records. A belief game
    takes its predictor from a `predictors/` folder beside `directory` when there is one (so an
    archived set of checkpoints stays together), else from the folder it was trained with
    (`--predictors`, recorded in meta.json) if that exists, else the shipped one. A missing,
    empty, corrupt or altered policy.pt says which command regenerates it."""
    check_method(method)
    folder = Path(directory) if directory is not None else policy_dir(method)
    path = folder / "policy.pt"
    if not path.is_file():
        if directory is None:  # the shipped location: a training run exports elsewhere unless told
            raise FileNotFoundError(
                f"no {method} checkpoint at {where(path)}; train it with `{train_command(method)}` "
                f"and load runs/{method}/export (e.g. --policy-dir {method}=runs/{method}/export)"
            )
        raise FileNotFoundError(f"no {method} checkpoint at {path}; train it with `{train_command(method)}`")
    scene_config = scene_config or SceneConfig()
    meta = policy_meta(folder)
    check_policy_method(meta, folder, method)
    verify_checksum(folder, method, meta)
    recorded = meta.get("config", {}).get("game", {})
    check_policy_scene(recorded, folder, method, scene_config)
    try:
        solver = ReachAvoidSolver.load(path)
    except CheckpointError as e:
        raise ArtifactError(f"{e}; {_regenerate(method, meta)}") from None
    # the failure buffer it was trained with (0 where none is recorded), so its value keeps its meaning
    game = make_game(
        method,
        scene_config=scene_config,
        predictor_dir=_predictor_dir(folder, meta),
        failure_buffer=float(recorded.get("failure_buffer", 0.0)),
    )
    if solver.obs_dim != game.obs_dim:
        raise ArtifactError(
            f"{path} expects {solver.obs_dim}-D observations but the {method} game has "
            f"{game.obs_dim}; retrain with `{train_command(method)}`"
        )
    return solver, game
