"""Run several training runs at once, one spawned process each (``reproduce --jobs N``).

Each run is an independent ``train`` call with its own run directory, seed and
checkpoints, so running it in another process changes nothing it computes (tested equal
to the serial runs). The parent only schedules, shows one progress bar over the
iterations of all runs (read from their ``metrics.csv``) and relays signals:

* A child leaves the terminal's process group on start, so a Ctrl-C reaches only the
  parent, which forwards each SIGINT/SIGTERM once to every running child. The children
  finish their iteration and save (``deferred_interrupts``); a second signal stops them
  at once. The parent then raises :class:`RunsInterrupted`; rerunning resumes.
* A run that fails is reported by name after the others have finished; its traceback
  is on stderr.

Written here because TorchRL has no launcher for whole training runs (its collectors
parallelise collection within one run, which ``--workers`` already uses).
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from torchrl_em.training.interrupts import EXIT_CODES, TrainingInterrupted


@dataclass
class Job:
    """One run: ``target(*args)`` in a child process; ``progress_file`` (a metrics CSV,
    one header line) shows how far it is out of ``iterations``."""

    name: str
    target: Callable
    args: tuple
    progress_file: Path
    iterations: int


class RunsFailed(RuntimeError):
    """Some runs ended with an error (named in the message); the others ran to the end."""


class RunsInterrupted(TrainingInterrupted):
    """SIGINT/SIGTERM during parallel runs: every started run saved its state."""

    def __init__(self, signal_number: int, saved: list[str], failed: Sequence[str] = ()):
        self.signal_number = signal_number
        self.iteration = None
        self.saved = saved
        name = signal.Signals(signal_number).name
        message = f"interrupted by {name}; runs saved: {', '.join(saved) or 'none was running'}"
        if failed:
            message += f"; runs failed before it (tracebacks above): {', '.join(failed)}"
        KeyboardInterrupt.__init__(self, message)


def _child(target: Callable, args: tuple) -> None:
    """A child's entry point: out of the terminal's process group, one thread, then
    ``target``; exit status 128 + signal when interrupted, 1 on an error."""
    if hasattr(os, "setpgrp"):
        os.setpgrp()
    import torch

    torch.set_num_threads(1)
    try:
        target(*args)
    except TrainingInterrupted as stop:
        sys.exit(stop.exit_code)


def run_jobs(jobs: Sequence[Job], max_parallel: int, *, progress: bool = True) -> None:
    """Run ``jobs``, at most ``max_parallel`` at a time, each in a spawned process.

    Raises:
        RunsInterrupted: a SIGINT/SIGTERM arrived (forwarded to the running children,
            which saved); runs not yet started were not started.
        RunsFailed: some runs failed (named); the others ran to the end.
    """
    if max_parallel < 1:
        raise ValueError(f"jobs must be >= 1, got {max_parallel}")
    context = multiprocessing.get_context("spawn")
    waiting = list(jobs)
    running: dict[str, multiprocessing.process.BaseProcess] = {}
    failed, saved, stopped = [], [], []

    def forward(signal_number, frame):
        stopped.append(signal_number)
        for process in list(running.values()):
            if process.pid is not None and process.exitcode is None:
                os.kill(process.pid, signal_number)

    handle = threading.current_thread() is threading.main_thread()
    previous = {s: signal.signal(s, forward) for s in EXIT_CODES} if handle else {}
    bar = _progress_bar(jobs, progress)
    try:
        while waiting or running:
            while waiting and len(running) < max_parallel and not stopped:
                job = waiting.pop(0)
                process = context.Process(target=_child, args=(job.target, job.args))
                process.start()
                running[job.name] = process
                if stopped:  # a signal came while it started
                    os.kill(process.pid, stopped[0])
            if stopped and not running:
                break
            for name, process in list(running.items()):
                process.join(timeout=0.2)
                if process.exitcode is None:
                    continue
                del running[name]
                if process.exitcode != 0 and stopped:
                    saved.append(name)
                elif process.exitcode != 0:
                    failed.append(f"{name} (exit status {process.exitcode})")
            if bar is not None:
                bar.n = sum(_rows(job.progress_file) for job in jobs)
                bar.set_postfix_str(", ".join(running), refresh=False)
                bar.refresh()
            time.sleep(0.5)
    finally:
        for process in running.values():  # only on an error here: let the runs save, then end
            if process.exitcode is None:
                os.kill(process.pid, signal.SIGTERM)
                process.join()
        for s, old in previous.items():
            signal.signal(s, old)
        if bar is not None:
            bar.close()
    if stopped:
        raise RunsInterrupted(stopped[0], saved, failed)
    if failed:
        raise RunsFailed(f"runs failed (their tracebacks are above): {', '.join(failed)}")


def _progress_bar(jobs: Sequence[Job], progress: bool):
    if not progress:
        return None
    from tqdm import tqdm

    names = ", ".join(job.name for job in jobs)
    total = sum(job.iterations for job in jobs)
    return tqdm(total=total, desc=f"{len(jobs)} runs", unit="it", postfix=names)


def _rows(path: Path) -> int:
    """Data rows of a metrics CSV so far (0 if absent)."""
    try:
        with open(path, "rb") as f:
            return max(0, sum(1 for _ in f) - 1)
    except OSError:
        return 0
