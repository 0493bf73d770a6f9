"""Benchmark harness: active-inference agents against SAC on the thesis' tasks (SPEC §5-6).

Registries (each a dict, so later suites, tasks, algorithms and profiles drop in):

- :data:`benchmarks.suites.SUITES`: which tasks x algorithms x seeds make a suite.
- :data:`benchmarks.tasks.TASKS`: the environments and how every agent's copy is built.
- :data:`benchmarks.algorithms.ALGORITHMS`: how each agent is constructed from a profile's hyperparameters.
- :data:`benchmarks.profiles.PROFILES`: episode lengths, budgets and hyperparameters per machine size.

Every (suite, task, algorithm, seed) is a :class:`benchmarks.jobs.Job`, written to its own JSON-lines file
(:mod:`benchmarks.store`); ``python -m benchmarks --help`` lists everything.
"""
