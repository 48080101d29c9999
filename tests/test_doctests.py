"""Every ``>>>`` example in the package's docstrings runs and prints what it shows
(what ``pytest --doctest-modules torchrl_em`` checks, inside the ordinary ``pytest -q``)."""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest
import torch

import torchrl_em

MODULES = sorted(
    name for _, name, _ in pkgutil.walk_packages(torchrl_em.__path__, prefix="torchrl_em.")
)


def examples(name: str) -> list[doctest.DocTest]:
    module = importlib.import_module(name)
    found = doctest.DocTestFinder(exclude_empty=True).find(module, name)
    return [test for test in found if test.examples]


WITH_EXAMPLES = [name for name in MODULES if examples(name)]


@pytest.fixture(autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_the_package_has_runnable_examples():
    """Guards against a finder that silently finds nothing."""
    count = sum(len(test.examples) for name in WITH_EXAMPLES for test in examples(name))
    assert count >= 40 and len(WITH_EXAMPLES) >= 8, (count, WITH_EXAMPLES)


@pytest.mark.parametrize("name", WITH_EXAMPLES)
def test_docstring_examples_run(name):
    tests = examples(name)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    for test in tests:
        runner.run(test)
    result = runner.summarize(verbose=False)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples failed in {name}"
