"""Content-hashed artifact store, stage declarations and the DAG runner.

This package knows nothing of the project using it (the caller passes a ``Project``): it
hashes parameters, code and inputs, publishes directories atomically under per-key locks,
records provenance and answers "is this up to date, and why not?".

Modules: ``pipeline`` (the facade), ``spec`` (stages.yaml), ``plan`` (params, keys, status),
``run`` (making artifacts), ``gc``, ``render`` (mermaid), ``project``, ``store`` (the
directory), ``stage`` (how a stage declares itself), ``hashing``, ``lock``, ``provenance``,
``errors``.
"""
