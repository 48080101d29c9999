"""The public API listed in ``torchrl_em.__all__``: every name importable and documented."""

import inspect

import pytest

import torchrl_em


@pytest.mark.parametrize("name", torchrl_em.__all__)
def test_public_name_is_importable_and_documented(name):
    obj = getattr(torchrl_em, name)
    doc = inspect.getdoc(obj) or ""
    assert len(doc) > 40, f"torchrl_em.{name} needs a docstring"


def test_all_has_no_duplicates():
    assert len(torchrl_em.__all__) == len(set(torchrl_em.__all__))


def test_trainer_pieces_and_engine_are_exported():
    assert {"EpisodeUpdateStepper", "EpisodeRepositoryHook", "trust_region_step"} <= set(
        torchrl_em.__all__
    )
