"""Limits every door shares (the CLI, the job parameters, the core's own checks)."""

#: the most steps one simulation or synthesis may take (the service has a lower, configurable limit)
MAX_STEPS = 1_000_000
