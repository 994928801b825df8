"""Execution logs: MCAP files written while a rollout runs, and read back for replay."""
