"""Benchmark tasks and metrics (imported as ``physgaia_env.tasks``)."""
