"""Benchmark harness: active-inference agents against SAC on the thesis' tasks (thesis §3.4.7, §3.5, §6.2.5).

Registries (each a dict, so later suites, tasks, algorithms and profiles drop in):

- :data:`benchmarks.suites.registry.SUITES`: which tasks x algorithms x seeds make a suite.
- :data:`benchmarks.suites.tasks.TASKS`: the environments and how every agent's copy is built.
- :data:`benchmarks.suites.algorithms.ALGORITHMS`: how each agent is constructed from a profile's
hyperparameters.
- :data:`benchmarks.suites.profiles.PROFILES`: episode lengths, budgets and hyperparameters per machine size.

Every (suite, task, algorithm, seed) is a :class:`benchmarks.harness.jobs.Job`, written to its own JSON-lines
file (:mod:`benchmarks.harness.store`); ``python -m benchmarks --help`` lists everything.
"""
