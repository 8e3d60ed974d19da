"""`gcs tune`: search chosen ``LawConfig`` constants with Optuna on an evaluator set.

A candidate is feasible only with no collision and no stalled drone on every training run; among
feasible ones the objective is the rank-weighted total delay (urgent classes count more), with
a drone that never arrived charged the whole run. The defaults are the first trial, so the
result is never worse than them on the training set; the search is bounded by a trial count
and a wall-clock timeout. The result is a ``[law]`` table a scenario file can carry.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from gcs.evaluate.families import family_scenario
from gcs.evaluate.runner import Run
from gcs.evaluate.runs import RunSpec, family_law

#: objective weight of each priority rank (1 = urgent); ranks beyond 3 weigh 1
RANK_WEIGHT = {1: 4.0, 2: 2.0, 3: 1.0}

#: constant -> (low, high, log scale): what `gcs tune --params` may search, in the law's
#: units at the families' scale (the defaults sit inside every range)
SPACE: dict[str, tuple[float, float, bool]] = {
    "k3": (0.01, 0.3, True),
    "r_avoid": (0.6, 1.6, False),
    "r_miss": (0.3, 1.0, False),
    "r_hold": (0.2, 0.6, False),
    "return_tau": (0.3, 3.0, True),
    "cross_track_gain": (0.3, 3.0, True),
    "keep_right": (0.0, 2.0, False),
    "filter_side_gain": (0.0, 1.5, False),
    "filter_urgent_share": (0.0, 0.5, False),
    "filter_margin": (0.02, 0.2, False),
}
DEFAULT_PARAMS = ("k3", "r_avoid", "r_miss", "return_tau", "filter_side_gain")


@dataclass(frozen=True)
class Score:
    """How a law did on a set of runs."""

    collisions: int
    stalls: int
    not_arrived: int
    objective: float  # rank-weighted delay, seconds per run
    urgent_delay_s: float | None  # mean delay of rank-1 drones that arrived
    mean_delay_s: float | None
    arrival_rate: float
    min_separation_m: float | None = None  # smallest over the runs

    @property
    def feasible(self) -> bool:
        return self.collisions == 0 and self.stalls == 0

    def key(self) -> tuple[int, float]:
        """Sort key: feasible first, then by objective."""
        return (0 if self.feasible else 1, self.objective)


def score(rows: Iterable[Mapping[str, Any]]) -> Score:
    """The constraint counts and the weighted delay of a set of run rows."""
    rows = list(rows)
    seps = [float(r["min_separation_m"]) for r in rows if r["min_separation_m"] is not None]
    total = 0.0
    urgent: list[float] = []
    every: list[float] = []
    n_veh = missing = 0
    for r in rows:
        for v in r["vehicles"]:
            n_veh += 1
            w = RANK_WEIGHT.get(int(v["rank"]), 1.0)
            if v["arrived"]:
                d = max(0.0, float(v["delay_s"]))
                every.append(d)
                if int(v["rank"]) == 1:
                    urgent.append(d)
            else:
                missing += 1
                d = float(r["duration_s"])
            total += w * d
    return Score(
        collisions=sum(int(r["collisions"]) for r in rows),
        stalls=sum(int(r["stalls"]) for r in rows),
        not_arrived=missing,
        objective=total / max(1, len(rows)),
        urgent_delay_s=sum(urgent) / len(urgent) if urgent else None,
        mean_delay_s=sum(every) / len(every) if every else None,
        arrival_rate=(n_veh - missing) / max(1, n_veh),
        min_separation_m=min(seps) if seps else None,
    )


def with_law(specs: Sequence[RunSpec], law: Mapping[str, Any]) -> list[RunSpec]:
    items = tuple(sorted(law.items()))
    return [dataclasses.replace(s, law=items) for s in specs]


def valid_law(spec: RunSpec, law: Mapping[str, Any]) -> bool:
    """Whether the overrides make a consistent ``LawConfig`` for this spec's family."""
    try:
        family_law(family_scenario(spec.family, spec.n, spec.seed), with_law([spec], law)[0])
    except ValueError:
        return False
    return True


def defaults_of(spec: RunSpec, params: Sequence[str]) -> dict[str, float]:
    """The values the family's law gives the searched constants (trial 0)."""
    cfg = family_law(family_scenario(spec.family, spec.n, spec.seed), spec)
    return {p: float(getattr(cfg, p)) for p in params}


@dataclass
class TuneResult:
    law: dict[str, float]  # the tuned constants
    defaults: dict[str, float]
    train_default: Score
    train_tuned: Score
    trials: int


def tune(
    run: Run,
    train: Sequence[RunSpec],
    params: Sequence[str],
    *,
    trials: int,
    timeout_s: float,
    seed: int = 0,
    batch_drones: int = 1200,
    on_trial: Callable[[int, Score], None] | None = None,
) -> TuneResult:
    """Search ``params`` over ``train`` with ``run`` (a ``gcs.evaluate.runner.session``)."""
    import optuna

    unknown = [p for p in params if p not in SPACE]
    if unknown:
        raise ValueError(f"cannot tune {', '.join(unknown)} (tunable: {', '.join(SPACE)})")
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    defaults = defaults_of(train[0], params)
    scores: dict[int, Score] = {}

    def objective(trial: optuna.Trial) -> float:
        law = {}
        for p in params:
            lo, hi, log = SPACE[p]
            law[p] = trial.suggest_float(p, min(lo, defaults[p]), max(hi, defaults[p]), log=log)
        if not valid_law(train[0], law):
            trial.set_constraint("collisions_and_stalls", 1.0)
            return math.inf
        s = score(run(with_law(train, law), batch_drones, None))
        scores[trial.number] = s
        trial.set_constraint("collisions_and_stalls", float(s.collisions + s.stalls))
        if on_trial:
            on_trial(trial.number, s)
        return s.objective

    sampler = optuna.samplers.TPESampler(seed=seed)
    study = optuna.create_study(direction="minimize", sampler=sampler)
    study.enqueue_trial(defaults)
    study.optimize(objective, n_trials=trials, timeout=timeout_s)
    done = [t for t in study.trials if t.number in scores]
    best = min(done, key=lambda t: scores[t.number].key())
    law = {p: float(best.params[p]) for p in params}
    return TuneResult(law, defaults, scores[0], scores[best.number], len(study.trials))


def law_toml(law: Mapping[str, Any], note: str = "") -> str:
    """The ``[law]`` table as TOML text, the way a scenario file carries it."""
    rows = [f"# {line}" for line in note.splitlines() if line] + ["[law]"]
    rows += [f"{k} = {_toml(v)}" for k, v in law.items()]
    return "\n".join(rows) + "\n"


def _toml(value: Any) -> str:
    """A law constant as a TOML value (numbers and flags are all a law table holds)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    raise TypeError(f"cannot write {type(value).__name__} as a law constant")
