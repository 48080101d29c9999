"""InterruptProofFactory: collector workers ignore SIGINT/SIGTERM, the main process not."""

import multiprocessing
import signal

from torchrl_em.training.interrupts import EXIT_CODES, InterruptProofFactory


def _ignored() -> list[bool]:
    return [signal.getsignal(number) == signal.SIG_IGN for number in EXIT_CODES]


def _in_worker(factory, results) -> None:
    before = _ignored()
    built = factory()
    results.put((before, built, _ignored()))


def test_a_worker_ignores_the_signals_and_the_main_process_keeps_its_handlers():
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
