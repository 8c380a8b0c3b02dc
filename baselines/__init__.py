"""Baseline agents, installed as the package ``skena_baselines``.

Each registers in the ``skena_bench.agents`` entry-point group, like a user's plugin.
"""
