"""Ctrl-C (SIGINT) and SIGTERM during training: finish the iteration, save, then stop.

Inside :func:`deferred_interrupts` the first SIGINT or SIGTERM only sets a flag; the
trainer's :class:`~torchrl_em.trainers.RunRecorder` checks it after each iteration,
writes ``policy.pt`` and a checkpoint of that iteration (so ``--resume`` continues
exactly where it stopped), and raises
:class:`TrainingInterrupted`. A second signal interrupts at once (plain
``KeyboardInterrupt``, nothing saved beyond the last checkpoint).
"""

from __future__ import annotations

import contextlib
import multiprocessing
import signal
import sys
import threading
from collections.abc import Iterator

#: Exit status of the command line for each signal (128 + the signal's number).
EXIT_CODES = {signal.SIGINT: 130, signal.SIGTERM: 143}


class TrainingInterrupted(KeyboardInterrupt):
    """A run stopped by SIGINT or SIGTERM after saving its state.

    Attributes:
        signal_number: the signal received.
        iteration: the last iteration completed and saved.
        saved: paths written when it stopped (``policy.pt``, ``checkpoint.pt``).
    """

    def __init__(self, signal_number: int, iteration: int, saved: list[str]):
        self.signal_number = signal_number
        self.iteration = iteration
        self.saved = saved
        name = signal.Signals(signal_number).name
        super().__init__(f"interrupted by {name} after iteration {iteration}")

    @property
    def exit_code(self) -> int:
        return EXIT_CODES.get(self.signal_number, 128 + int(self.signal_number))


class InterruptFlag:
    """The signal received so far (``None``: none)."""

    def __init__(self) -> None:
        self.signal_number: int | None = None

    def __bool__(self) -> bool:
        return self.signal_number is not None


class InterruptProofFactory:
    """An env factory for collector workers that first makes its worker ignore SIGINT
    and SIGTERM: a Ctrl-C in a terminal (sent to the whole process group) or a SIGTERM to
    every process then stops only the main process, which finishes its iteration, saves
    and shuts the workers down (a worker that took the signal would exit mid-batch and
    leave the main process waiting). Spawned workers start with no signal blocked, so the
    worker itself has to do it. Picklable, as spawned workers need; called in the main
    process (e.g. by TorchRL's ``EnvCreator`` for a probe) it changes nothing."""

    def __init__(self, factory) -> None:
        self.factory = factory

    def __call__(self):
        if multiprocessing.parent_process() is not None:  # in a worker
            with contextlib.suppress(ValueError):  # not the worker's main thread
                for number in EXIT_CODES:
                    signal.signal(number, signal.SIG_IGN)
        return self.factory()


@contextlib.contextmanager
def deferred_interrupts(enabled: bool = True, saving: bool = True) -> Iterator[InterruptFlag]:
    """Catch SIGINT/SIGTERM into the yielded flag (main thread only; elsewhere, or with
    ``enabled=False``, signals behave as usual and the flag stays unset). ``saving``: the
    run has a directory to save to (only the message depends on it)."""
    flag = InterruptFlag()
    if not enabled or threading.current_thread() is not threading.main_thread():
        yield flag
        return

    def handler(signal_number, frame):
        if flag:  # second signal: stop now
            raise KeyboardInterrupt
        flag.signal_number = signal_number
        name = signal.Signals(signal_number).name
        then = "stopping after this iteration" + (" and saving" if saving else "")
        print(
            f"\n{name} received: {then} (again to stop now)",
            file=sys.stderr,
            flush=True,
        )

    previous = {s: signal.signal(s, handler) for s in EXIT_CODES}
    try:
        yield flag
    finally:
        for s, old in previous.items():
            signal.signal(s, old)
