"""`reproduce`'s independent trainings run side by side, one process each, the cores split between them.

Why: a nano training is too small to keep two cores busy as two threads of one process. On
this 2-core CPU two 1-thread trainings side by side made 1.1-1.3x the samples per second of one
2-thread training (benchmarks/README.md), and the demo's VAD and oracle trained together in
17.6 min where one after the other took about 20.6. So the VAD baselines and the controls of
every seed (none needs another's output) train together, and the CausalVAD runs train beside
the scoring of everything else (reproduce/pipeline.py).

This is not distributed training (that is ``torchrun``, engine/distributed.py): each process
trains a whole, separate run with its own seed, exactly as ``causalvad train`` would, and writes
its own run folder (atomic checkpoints; an interrupted run resumes from its last.pt). Workers are
spawned (no fork of a process holding torch's thread pools) and each sets its torch threads before
any work. A run trained with 1 thread differs from the same run with 2 threads in the last bits of
its floating-point sums, as any change of thread count does; ``--jobs 1`` trains one at a time with
every thread.
"""

from __future__ import annotations

import concurrent.futures
import json
import multiprocessing
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import torch
from tqdm import tqdm

from causalvad.data.store import StoreError, open_store
from causalvad.threads import apply_threads

POLL_SECONDS = 2.0
STOP_SECONDS = 10.0  # terminate, then kill, the workers of a stopped BackgroundTrainings


@dataclass(frozen=True)
class TrainingJob:
    """One run to train: ``cfg`` on ``world``'s train split into ``run`` (with a SCIS ``dictionary``)."""

    label: str
    cfg: object
    world: Path
    run: Path
    dictionary: Path | None = None


def train_stage(cfg, world: Path, run: Path, dictionary: Path | None, progress: bool) -> Path:
    """Train one run unless it is finished (``summary.json``); resume it from ``last.pt`` if interrupted."""
    from causalvad.engine.train import train  # heavy: torch

    run = Path(run)
    if (run / "summary.json").exists():
        return run
    train(cfg, world, run, resume=(run / "last.pt").exists(), dictionary_path=dictionary, progress=progress)
    return run


def unfinished(jobs: list[TrainingJob]) -> list[TrainingJob]:
    """The jobs whose run has no ``summary.json`` yet (``train_stage`` would train them)."""
    return [job for job in jobs if not (Path(job.run) / "summary.json").exists()]


def worker_layout(jobs: int, threads: int, pending: int) -> tuple[int, int]:
    """(processes, threads each) for ``pending`` trainings with at most ``jobs`` at once on ``threads`` threads."""
    if jobs < 1 or threads < 1:
        raise ValueError(f"--jobs and --threads must be positive, got jobs={jobs}, threads={threads}")
    processes = max(1, min(jobs, pending, threads))
    return processes, max(1, threads // processes)


def train_side_by_side(jobs: list[TrainingJob], max_jobs: int, threads: int, progress: bool, log=None) -> None:
    """Train every unfinished job, at most ``max_jobs`` at a time, ``threads`` torch threads in all.

    One job (or ``max_jobs`` 1) trains in this process with every thread. Otherwise the first
    failure is reported at once, the other trainings are let finish (their runs are kept), and
    the failure is raised after them, naming its run."""
    pending = unfinished(jobs)
    if not pending:
        return
    processes, per_job = worker_layout(max_jobs, threads, len(pending))
    if processes == 1:
        for job in pending:
            _say(log, progress, f"training {job.label}")
            train_stage(job.cfg, job.world, job.run, job.dictionary, progress)
        return
    BackgroundTrainings(pending, processes, per_job, progress, log).wait()


def _ready(job: TrainingJob) -> bool:
    """Whether ``job`` can start: it needs no dictionary, or its dictionary has been built."""
    return job.dictionary is None or Path(job.dictionary).exists()


class BackgroundTrainings:
    """``jobs`` training in ``processes`` spawned worker processes of ``threads_each`` torch threads,
    while this process goes on with other work; ``wait()`` shows their progress until they end.

    The jobs start in their order. From the first one whose dictionary is not built yet, they are
    held (so the order is kept) until ``release()``, which this process calls once it has built them."""

    def __init__(self, jobs: list[TrainingJob], processes: int, threads_each: int, progress: bool, log=None):
        self.jobs, self.progress, self.threads_each = jobs, progress, threads_each
        _say(log, progress, f"training {', '.join(j.label for j in jobs)} in {processes} worker process{'es' if processes > 1 else ''}, "
                            f"{threads_each} thread{'s' if threads_each > 1 else ''} each (--jobs)")
        self.pool = concurrent.futures.ProcessPoolExecutor(processes, mp_context=multiprocessing.get_context("spawn"))
        first_held = next((i for i, job in enumerate(jobs) if not _ready(job)), len(jobs))
        self.held = list(jobs[first_held:])
        self.futures = {self.pool.submit(_train_in_worker, job, threads_each): job for job in jobs[:first_held]}

    def release(self) -> None:
        """Queue the held jobs, in order; each one's dictionary must exist by now."""
        missing = [job for job in self.held if not _ready(job)]
        if missing:
            raise FileNotFoundError(f"training {missing[0].label}: its dictionary {missing[0].dictionary} was not built")
        self.futures.update({self.pool.submit(_train_in_worker, job, self.threads_each): job for job in self.held})
        self.held = []

    def done(self) -> bool:
        """Whether every training has ended (finished or failed); ``wait()`` still reports them."""
        return not self.held and all(future.done() for future in self.futures)

    def ended(self, runs) -> bool | None:
        """None while any of ``runs`` still trains (or waits to, or is held); else whether all of them
        finished (a run that was finished before, so not among the jobs, counts as finished)."""
        wanted = {Path(run) for run in runs}
        if any(Path(job.run) in wanted for job in self.held):
            return None
        futures = [future for future, job in self.futures.items() if Path(job.run) in wanted]
        if not all(future.done() for future in futures):
            return None
        return all(future.exception() is None for future in futures)

    def stop(self) -> None:
        """End the trainings now (this process is failing): cancel the queued ones, terminate the
        workers; each run resumes from its last checkpoint the next time it is trained. Loops until
        no child is left, since the pool's manager thread may still start a worker meanwhile (one
        outlived a single terminate in CI); after ``STOP_SECONDS`` the stragglers are killed."""
        self.pool.shutdown(wait=False, cancel_futures=True)
        deadline = time.monotonic() + STOP_SECONDS
        while children := multiprocessing.active_children():
            for child in children:
                child.terminate() if time.monotonic() < deadline else child.kill()
            for child in children:
                child.join(timeout=0.5)
            if time.monotonic() > deadline + STOP_SECONDS:
                break  # never hang a failing run on a child that will not die

    def wait(self) -> None:
        """Block until every training ended; raise the first failure (naming its run) after the rest finished."""
        failures: list[tuple[TrainingJob, BaseException]] = []
        self.release()  # nothing is left held once this process waits
        bars = _Bars(self.jobs, self.progress)
        remaining = set(self.futures)
        try:
            while remaining:
                done, remaining = concurrent.futures.wait(remaining, timeout=POLL_SECONDS)
                bars.update()
                for future in done:
                    job = self.futures[future]
                    if future.exception() is not None:
                        failures.append((job, future.exception()))
                        print(f"training {job.label} ({job.run}) failed: {future.exception()}; waiting for the other "
                              "trainings to finish (their runs are kept)", file=sys.stderr)
                    else:
                        bars.finish(job)
        finally:
            bars.close()
            self.pool.shutdown()
        if failures:
            job, error = failures[0]
            raise RuntimeError(f"training {job.label} into {job.run} failed: {error}") from error


class Lane:
    """What ``train_beside`` hands its ``meanwhile``: ``between()``, to call between units of
    work, takes every thread back once the background trainings have ended; ``wait_for(runs)``
    waits until those runs have trained (True) or failed (False; ``wait()`` raises it later)."""

    def __init__(self, trainings: "BackgroundTrainings", threads: int, progress: bool, log=None):
        self.trainings, self.threads, self.progress, self.log = trainings, threads, progress, log

    def between(self) -> None:
        if torch.get_num_threads() < self.threads and self.trainings.done():
            torch.set_num_threads(self.threads)
            _say(self.log, self.progress, f"the trainings have ended: the scoring goes on with {self.threads} threads")

    def wait_for(self, runs: list[Path]) -> bool:
        wanted = {Path(run) for run in runs}
        if any(Path(job.run) in wanted for job in self.trainings.held):
            raise RuntimeError("waiting for a held training: release() the background trainings first")
        while (ended := self.trainings.ended(runs)) is None:
            time.sleep(POLL_SECONDS)
        self.between()
        return ended


def train_beside(background: list[TrainingJob], jobs: int, threads: int, meanwhile, progress: bool, log=None,
                 prepare=None) -> None:
    """Train the ``background`` runs (those whose scoring can wait, and CausalVAD, which needs VAD's
    dictionary); with ``jobs`` > 1 and a thread to spare, in worker processes while this process,
    on the threads left, runs ``prepare()`` (builds the dictionaries the held jobs need:
    ``BackgroundTrainings``) and then ``meanwhile(lane)`` (a ``Lane``): the pairs, the other
    planners' tables and audits, then each background run's as soon as it has trained, so no core
    idles while there is scoring to do. Without a thread to spare: ``prepare()``, the trainings
    side by side, then nothing."""
    pending = unfinished(background)
    if not pending or jobs < 2 or threads < 2:
        if prepare is not None:
            prepare()
        train_side_by_side(background, jobs, threads, progress, log=log)
        return
    processes, threads_each = worker_layout(jobs - 1, threads - 1, len(pending))  # one job and one thread kept here
    trainings = BackgroundTrainings(pending, processes, threads_each, progress, log)
    torch.set_num_threads(threads - processes * threads_each)
    try:
        if prepare is not None:
            _say(log, progress, f"meanwhile, on {torch.get_num_threads()} thread(s): what the held trainings need")
            prepare()
        trainings.release()
        _say(log, progress, f"meanwhile, on {torch.get_num_threads()} thread(s): the scoring of everything trained")
        meanwhile(Lane(trainings, threads, progress, log))
    except BaseException:
        trainings.stop()  # the runs resume from their last.pt on the next reproduce
        raise
    finally:
        torch.set_num_threads(threads)
    trainings.wait()


def _train_in_worker(job: TrainingJob, threads: int) -> str:
    apply_threads(threads)  # before any torch work in this fresh (spawned) process
    return str(train_stage(job.cfg, job.world, job.run, job.dictionary, progress=False))


def _say(log, progress: bool, message: str) -> None:
    if log is not None:
        log(message, progress)


class _Bars:
    """One tqdm bar per side-by-side training, owned by this process: each run's progress is read
    from the last step its log.jsonl records (the workers themselves print no bar)."""

    def __init__(self, jobs: list[TrainingJob], enabled: bool):
        self.jobs = jobs
        self.bars = {job.run: tqdm(total=_planned_steps(job), desc=job.label, position=i, disable=not enabled,
                                   dynamic_ncols=True, leave=True) for i, job in enumerate(jobs)}

    def update(self) -> None:
        for job in self.jobs:
            step = _logged_step(Path(job.run) / "log.jsonl")
            bar = self.bars[job.run]
            if step > bar.n:
                bar.update(step - bar.n)

    def finish(self, job: TrainingJob) -> None:
        bar = self.bars[job.run]
        if bar.total and bar.n < bar.total:
            bar.update(bar.total - bar.n)

    def close(self) -> None:
        for bar in self.bars.values():
            bar.close()


def _planned_steps(job: TrainingJob) -> int | None:
    """The steps ``causalvad train`` will run for ``job`` (None if its store cannot be read yet)."""
    from causalvad.engine.train import planned_steps  # heavy: torch

    try:
        return planned_steps(job.cfg.train, open_store(job.world, "train", verify=False))
    except (StoreError, OSError, ValueError):
        return None


def _logged_step(log_path: Path) -> int:
    """The last step a run's log.jsonl records (0 before its first record)."""
    try:
        lines = log_path.read_text().splitlines()
    except OSError:
        return 0
    for line in reversed(lines):
        try:
            return int(json.loads(line).get("step", 0))
        except (ValueError, AttributeError):
            continue  # a line being written
    return 0
