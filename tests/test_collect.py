"""Which runs of a queued experiment are its own (stages/collect.py): a stage whose dvc.lock entry holds
other params than the experiment's params.yaml is its parent's, left stale by a targeted `dvc exp run`."""

from stages.collect import ran_with, stage_names

PARAMS = {"checkpoint_every": 4, "task": {"tau": 1e-6, "start": "random"}, "datasets": {"maze8_10k": {"mazes": 10}}}


def lock_of(**params) -> dict:
    return {"stages": {"agent@maze8_10k-tdc": {"cmd": "python -m stages.agent maze8_10k tdc",
                                               "params": {"params.yaml": params}}}}  # fmt: skip


def test_a_stage_run_with_the_experiments_params_is_its_own():
    lock = lock_of(checkpoint_every=4, task={"tau": 1e-6, "start": "random"}, **{"datasets.maze8_10k": {"mazes": 10}})
    assert ran_with(lock, PARAMS, "agent@maze8_10k-tdc")


def test_a_stage_left_with_other_params_or_never_run_is_not():
    assert not ran_with(lock_of(task={"tau": 1e-6, "start": "first"}), PARAMS, "agent@maze8_10k-tdc")
    assert not ran_with(lock_of(**{"datasets.maze8_10k": {"mazes": 11}}), PARAMS, "agent@maze8_10k-tdc")
    assert not ran_with(lock_of(agent={"seed": 0}), PARAMS, "agent@maze8_10k-tdc")  # a key params.yaml lacks
    assert not ran_with(lock_of(checkpoint_every=4), PARAMS, "evaluate@maze8_10k-tdc")  # no lock entry


def test_each_run_has_an_agent_and_an_evaluate_stage():
    assert stage_names("maze16_10k", "sparse") == ("agent_sparse@maze16_10k", "evaluate_sparse@maze16_10k")
    assert stage_names("maze16_10k", "vae") == ("agent@maze16_10k-vae", "evaluate@maze16_10k-vae")
