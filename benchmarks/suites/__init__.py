"""What runs: suites, tasks and their environments, agent builders and profiles, and the batched ch. 4
experiments."""
