"""RunRecorder's stall warning follows the run's stall_patience."""

import warnings

from torchrl_em import preset, train


def _stall_warnings(**overrides):
    # lr ~0: the policy cannot learn, so the 100-episode mean stays flat
    config = preset("lem", "cartpole", seed=1, batch_steps=400, lem=dict(lr=1e-9), **overrides)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        train(config, progress=False)
    return [str(w.message) for w in caught if str(w.message).startswith("stall:")]


def test_stall_patience_sets_when_a_flat_run_warns():
    short = _stall_warnings(iterations=6, stall_patience=2)
    assert short and "in 2 iterations" in short[0]  # the property was exercised
    assert not _stall_warnings(iterations=6, stall_patience=10)  # not yet 10 iterations
