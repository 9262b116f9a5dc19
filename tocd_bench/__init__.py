"""tocd-bench: task-oriented co-design of communication, computing and control, benchmarked."""

__version__ = "0.1.0"
