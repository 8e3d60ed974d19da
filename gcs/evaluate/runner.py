"""Run a list of ``RunSpec`` in batches, in this process or on a dask cluster.

Specs that differ only by seed fly one law on one link, so they are cut into batches of at
most ``batch_drones`` drones (``gcs.evaluate.batch``); a batch is the unit of work. With more
than one worker the batches go to a dask ``LocalCluster`` (one process per worker, so the
numpy work runs on separate cores) or to an existing cluster named by its scheduler address:
one path either way, ``Client.submit`` and ``as_completed``. One worker runs them here.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

from gcs.evaluate.batch import simulate_batch
from gcs.evaluate.families import VOLUMETRIC, family_scenario
from gcs.evaluate.orca_peer import fly_orca
from gcs.evaluate.runs import PEER_ORCA, RunSpec, family_law, run_row, time_limit_s

Row = dict[str, Any]
Progress = Callable[[int], None]  # called with the number of runs just finished

DEFAULT_BATCH_DRONES = 1200


def build_specs(
    families: list[str],
    sizes: list[int],
    seeds: range,
    methods: list[str],
    filters: list[bool],
    link: tuple[float, int, float],
    law: dict[str, Any],
    time_factor: float = 3.0,
) -> list[RunSpec]:
    """Every run of the grid, families x sizes x methods x filters x seeds (ORCA, flying in
    the plane, skips the volumetric families: ``planar_peer_skips`` names them)."""
    law_items = tuple(sorted(law.items()))
    return [
        RunSpec(f, n, s, m, flt, link[0], link[1], link[2], law_items, time_factor)
        for f in families
        for n in sizes
        for m in methods
        for flt in filters
        for s in seeds
        if not (m == PEER_ORCA and f in VOLUMETRIC)
    ]


def planar_peer_skips(families: list[str]) -> list[str]:
    """The families of ``families`` a planar peer (ORCA) does not fly."""
    return [f for f in families if f in VOLUMETRIC]


def run_batch(specs: Sequence[RunSpec]) -> list[Row]:
    """Fly specs sharing one batch key as one swarm; their rows, in order."""
    first = specs[0]
    if any(s.batch_key() != first.batch_key() for s in specs):
        raise ValueError("run_batch: specs of one batch must differ by seed only")
    scenarios = [family_scenario(s.family, s.n, s.seed) for s in specs]
    cfg = family_law(scenarios[0], first)
    limits = [time_limit_s(sc, s) for sc, s in zip(scenarios, specs, strict=True)]
    if first.method == PEER_ORCA:  # the peer flies each run on its own
        return [
            run_row(s, fly_orca(sc, cfg, limit))
            for s, sc, limit in zip(specs, scenarios, limits, strict=True)
        ]
    seeds = [s.seed for s in specs]
    records = simulate_batch(scenarios, first.method, cfg, seeds, link=first.link, timeout_s=limits)
    return [run_row(s, r) for s, r in zip(specs, records, strict=True)]


def batches(
    specs: Sequence[RunSpec], batch_drones: int = DEFAULT_BATCH_DRONES
) -> list[list[RunSpec]]:
    """Specs grouped by batch key (first-seen order), each group cut to ``batch_drones``."""
    groups: dict[tuple[Any, ...], list[RunSpec]] = {}
    for s in specs:
        groups.setdefault(s.batch_key(), []).append(s)
    out: list[list[RunSpec]] = []
    for group in groups.values():
        per = max(1, batch_drones // max(1, group[0].n))
        out += [group[i : i + per] for i in range(0, len(group), per)]
    return out


def evaluate(
    specs: Sequence[RunSpec],
    *,
    workers: int = 1,
    scheduler: str | None = None,
    batch_drones: int = DEFAULT_BATCH_DRONES,
    progress: Progress | None = None,
) -> Iterator[Row]:
    """Rows of every spec, yielded as their batch finishes (not in spec order)."""
    with session(workers, scheduler) as run:
        yield from run(specs, batch_drones, progress)


Run = Callable[[Sequence[RunSpec], int, Progress | None], Iterator[Row]]


@contextmanager
def session(workers: int = 1, scheduler: str | None = None) -> Iterator[Run]:
    """A runner of spec lists that keeps its cluster between calls (`gcs tune` runs many)."""
    if scheduler is None and workers <= 1:
        yield _here
        return
    with _client(workers, scheduler) as client:

        def on_cluster(
            specs: Sequence[RunSpec], batch_drones: int, progress: Progress | None
        ) -> Iterator[Row]:
            from dask.distributed import as_completed

            work = batches(specs, batch_drones)
            # the biggest batches first, so no long one starts last
            work.sort(key=lambda b: -sum(s.n for s in b))
            futures = [client.submit(run_batch, b, pure=False) for b in work]
            for fut in as_completed(futures):
                rows = fut.result()
                if progress:
                    progress(len(rows))
                yield from rows
                fut.release()

        yield on_cluster


def _here(specs: Sequence[RunSpec], batch_drones: int, progress: Progress | None) -> Iterator[Row]:
    for b in batches(specs, batch_drones):
        rows = run_batch(b)
        if progress:
            progress(len(rows))
        yield from rows


@contextmanager
def _client(workers: int, scheduler: str | None) -> Iterator[Any]:
    """A dask client: of the cluster at ``scheduler``, or of a local one of ``workers``."""
    from dask.distributed import Client, LocalCluster

    if scheduler is not None:
        with Client(scheduler, timeout="10s") as client:
            yield client
        return
    # one numpy thread per worker process: the cores are the workers
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    with (
        LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",
            silence_logs=40,
        ) as cluster,
        Client(cluster) as client,
    ):
        yield client
