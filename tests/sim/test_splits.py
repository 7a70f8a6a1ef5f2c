"""The committed train/test splits: what the rules give, disjoint, and never the base instance."""

from __future__ import annotations

import pytest

from funcanon.sim import splits


def test_committed_splits_are_what_the_rules_give() -> None:
    assert splits.build()["tasks"] == splits.load()


@pytest.mark.parametrize("task", ["put_in", "pour", "water"])
def test_train_and_test_never_share_an_instance(task: str) -> None:
    for role in splits.roles(task):
        base = splits.choices(task, role, "pose", "test")
        for level in ("instance", "category"):
            train = set(splits.choices(task, role, level, "train"))
            test = set(splits.choices(task, role, level, "test"))
            assert train and test and not train & test
            assert not set(base) & test


def test_bad_names_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown level"):
        splits.choices("pour", "actor", "planet", "test")
    with pytest.raises(ValueError, match="unknown split"):
        splits.choices("pour", "actor", "instance", "validation")
