"""Running and storing jobs: jobs, runners (process pool, Ray), the JSON-lines store, recording, progress,
machine facts."""
