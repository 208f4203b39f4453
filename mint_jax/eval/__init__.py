"""Closed-loop evaluation: batched MJX rollouts with the policy in the loop (`mjx.py`) and their
results, plots and GIFs (`report.py`)."""
