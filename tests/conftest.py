"""Suite-wide pytest hooks.

`make test` runs the suite on two pytest-xdist workers, one file per unit (`--dist loadfile`); with
`--no-loadscope-reorder` files are handed out in collection order (xdist otherwise puts the files with
the most tests first), so the few that take minutes (multi-process training, the quickstart) go first
and the short ones fill in around them. Serial runs are unaffected apart from the order.
"""

# the slowest files on the 2-core CI machine (README "Tests"): 1.5-17 minutes each beside the other worker
LONG_FIRST = ("test_quickstart.py", "test_multihost_train.py", "test_exact_resume.py", "test_mint4b_sharded.py",
              "test_sim.py", "test_train_resilience.py", "test_policy_train.py", "test_tokenizer_train.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONG_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(LONG_FIRST)))  # stable: file order kept otherwise
