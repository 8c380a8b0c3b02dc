"""Baseline agents. Each registers in the ``skena_bench.agents`` entry-point group, like a user's plugin."""
