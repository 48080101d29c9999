"""InterruptProofFactory: collector workers ignore SIGINT/SIGTERM, the main process not."""

import multiprocessing
import signal

import pytest

from torchrl_em.training.interrupts import EXIT_CODES, InterruptProofFactory


def _ignored() -> list[bool]:
    return [signal.getsignal(number) == signal.SIG_IGN for number in EXIT_CODES]


def _in_worker(factory, results) -> None:
    before = _ignored()
    built = factory()
    results.put((before, built, _ignored()))


@pytest.fixture
def default_handlers():
    """The signals at their default handlers, as in a terminal (a job started in the
    background by a non-interactive shell inherits SIGINT ignored), restored after."""
    saved = {number: signal.getsignal(number) for number in EXIT_CODES}
    for number in EXIT_CODES:
        signal.signal(number, signal.SIG_DFL)
    yield
    for number, handler in saved.items():
        signal.signal(number, handler)


def test_a_worker_ignores_the_signals_and_the_main_process_keeps_its_handlers(default_handlers):
    factory = InterruptProofFactory(dict)  # any picklable zero-argument env factory
    assert not any(_ignored())
    assert factory() == {}  # called here (as EnvCreator's probe is): nothing changes
    assert not any(_ignored())

    context = multiprocessing.get_context("spawn")  # as TorchRL starts its workers
    results = context.Queue()
    worker = context.Process(target=_in_worker, args=(factory, results))
    worker.start()
    before, built, after = results.get(timeout=60)
    worker.join(timeout=60)
    assert worker.exitcode == 0
    assert before == [False, False]  # a spawned worker starts with the default handlers
    assert built == {} and after == [True, True]
