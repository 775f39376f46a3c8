"""What a sweep is asked for (`Request`: methods, training seeds, scenes, preset, settings, evaluation),
and the parsers of its seed and name lists; `Request.command` is the `slide sweep` line that asks for it."""

from __future__ import annotations

import os
import shlex
from dataclasses import asdict, dataclass, field
from pathlib import Path

from slide import presets
from slide.config import DEFAULT_SCENE, SCENES
from slide.policy_io import POLICY_METHODS

__all__ = ["Request", "parse_seeds", "parse_list", "PREDICTOR_FOR", "MAX_SEEDS", "command_text", "setting_text"]

PREDICTOR_FOR = {"marginal-ra": "marginal", "slide": "cbp"}  # robust-ra needs none


def command_text(parts) -> str:
    """A command line as a shell would read it back."""
    return " ".join(shlex.quote(str(a)) for a in parts)


def setting_text(v) -> str:
    """A --set value as the command line writes it (booleans lower case)."""
    return ("true" if v else "false") if isinstance(v, bool) else str(v)


MAX_SEEDS = 10_000  # seeds one list may hold (a typo such as 0-10000000000 is refused, not expanded)


def parse_seeds(text: str, flag: str = "--seeds") -> tuple[int, ...]:
    """'0-4' -> (0, 1, 2, 3, 4); '1,2' -> (1, 2); '0-2,7' -> (0, 1, 2, 7). Seeds lie in [0, 2**63 - 1],
    listed once, at most MAX_SEEDS of them."""
    from slide.checks import SEED_MAX

    seeds: list[int] = []
    for part in (p.strip() for p in str(text).split(",")):
        lo, dash, hi = part.partition("-")
        try:
            a, b = (int(lo), int(hi)) if dash else (int(part), int(part))
        except ValueError:
            raise ValueError(f"{flag} {text!r}: expected seeds like 0-4 or 1,2 (non-negative integers)") from None
        if a > b:
            raise ValueError(f"{flag} {text!r}: the range {part} goes down; write it as {b}-{a}")
        if b > SEED_MAX:
            raise ValueError(f"{flag} {text!r}: a seed must lie in [0, 2**63 - 1], got {b}")
        if len(seeds) + b - a + 1 > MAX_SEEDS:
            raise ValueError(f"{flag} {text!r} lists more than {MAX_SEEDS} seeds")
        seeds += range(a, b + 1)
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"{flag} {text!r} lists a seed twice")
    return tuple(seeds)


def parse_list(text: str, allowed: tuple[str, ...] | list[str], flag: str) -> tuple[str, ...]:
    """'a,b' -> ('a', 'b'), each one of `allowed`, none twice."""
    names = tuple(s.strip() for s in str(text).split(",") if s.strip())
    if not names:
        raise ValueError(f"{flag} is empty; choose from {', '.join(allowed)}")
    bad = [n for n in names if n not in allowed]
    if bad:
        raise ValueError(f"{flag}: unknown {', '.join(map(repr, bad))}; choose from {', '.join(allowed)}")
    if len(set(names)) != len(names):
        raise ValueError(f"{flag} {text!r} names one twice")
    return names


@dataclass(frozen=True)
class Request:
    """What a sweep was asked for: everything that changes its results (not where or how it runs)."""

    methods: tuple[str, ...]
    seeds: tuple[int, ...]
    scenes: tuple[str, ...] = (DEFAULT_SCENE,)
    preset: str = "paper"
    settings: dict = field(default_factory=dict)  # SolverConfig fields, parsed (slide.presets.parse_settings)
    eval_seeds: tuple[int, ...] = (1, 2)
    trials: int = 1000
    human: str = "influenceable"
    predictors: str | None = None  # a trained predictors folder (one scene only)
    retrain_predictors: bool = False
    data_trajectories: int = 3000
    predictor_epochs: int = 30  # slide.train_predictor.TrainConfig's default
    device: str = "cpu"

    def __post_init__(self) -> None:
        parse_list(",".join(self.methods), POLICY_METHODS, "--methods")
        parse_list(",".join(self.scenes), tuple(SCENES), "--scene")
        if not self.seeds or not self.eval_seeds or min(self.seeds + self.eval_seeds) < 0:
            raise ValueError("--seeds and --eval-seeds need at least one non-negative seed each")
        if min(self.trials, self.data_trajectories, self.predictor_epochs) <= 0:
            raise ValueError(
                f"--trials, --data-trajectories and --predictor-epochs must be positive, got "
                f"{self.trials}, {self.data_trajectories}, {self.predictor_epochs}"
            )
        if self.device not in ("cpu", "cuda"):
            raise ValueError(f"--device {self.device!r}: choose cpu or cuda")
        if "seed" in self.settings or "device" in self.settings:
            raise ValueError("--set seed=/device=: the sweep sets them (use --seeds and --device)")
        from slide.humans import check_human_kind

        check_human_kind(self.human)
        presets.solver_config(self.preset, None, self.settings)  # an unknown preset or a bad --set fails here
        if self.predictors is not None:
            if self.retrain_predictors or len(self.scenes) != 1:
                raise ValueError(
                    "--predictors gives one scene's trained predictors: pass one --scene and no --retrain-predictors"
                )
            missing = [
                k
                for m in self.methods
                if (k := PREDICTOR_FOR.get(m)) and not (Path(self.predictors) / f"{k}.pt").is_file()
            ]
            if missing:
                raise FileNotFoundError(f"--predictors {self.predictors} lacks {', '.join(f'{k}.pt' for k in missing)}")

    def to_dict(self) -> dict:
        """The request as the manifest keeps it (JSON types; what a later run into the folder must match)."""
        d = asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()} | {
            "settings": dict(sorted(self.settings.items()))
        }

    def command(self, out: str | os.PathLike) -> str:
        """The `slide sweep` command line of this request into `out`."""
        d = Request(self.methods, self.seeds)
        parts = [
            "slide",
            "sweep",
            "--methods",
            ",".join(self.methods),
            "--seeds",
            ",".join(map(str, self.seeds)),
            "--scene",
            ",".join(self.scenes),
            "--preset",
            self.preset,
            *[x for k, v in sorted(self.settings.items()) for x in ("--set", f"{k}={setting_text(v)}")],
            "--eval-seeds",
            ",".join(map(str, self.eval_seeds)),
            "--trials",
            str(self.trials),
            "--human",
            self.human,
        ]
        parts += ["--predictors", self.predictors] if self.predictors else []
        parts += ["--retrain-predictors"] if self.retrain_predictors else []
        if self.data_trajectories != d.data_trajectories:
            parts += ["--data-trajectories", str(self.data_trajectories)]
        if self.predictor_epochs != d.predictor_epochs:
            parts += ["--predictor-epochs", str(self.predictor_epochs)]
        parts += ["--device", self.device] if self.device != d.device else []
        return command_text([*parts, "--out", str(out)])

    def solver_config(self, seed: int):
        """The SolverConfig of the run at training seed `seed` (preset, then --set, then seed and device)."""
        return presets.solver_config(self.preset, None, self.settings | {"seed": seed, "device": self.device})
