"""Content-hashed artifact store, stage declarations and the DAG runner.

This package knows nothing of RL: it hashes parameters, code and inputs, publishes directories
atomically under per-key locks, records provenance and answers "is this up to date, and why not?".
"""
