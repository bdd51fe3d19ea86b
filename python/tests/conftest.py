"""Shared fixtures: one small generated dataset per test session (one house per split)."""

import os

import pytest

import adanav


@pytest.fixture(scope="session")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    adanav.generate_dataset(root, train=4, val_seen=0, val_unseen=8, train_houses=1,
                            val_unseen_houses=1, seed=0)
    return root


@pytest.fixture(scope="session")
def val(data):
    """(episodes, gt) of the small val_unseen split."""
    d = os.path.join(data, "r2r", "val_unseen")
    return os.path.join(d, "val_unseen.json.gz"), os.path.join(d, "val_unseen_gt.json.gz")


@pytest.fixture(scope="session")
def train_split(data):
    return os.path.join(data, "r2r", "train", "train.json.gz")
