"""One SAC-based engine: DOMAIN / COMBO / MOPO extend its hooks (model_based.py, seed_stack.py,
sac.py, penalties.py, penalty_readings.py, discriminator.py, networks.py, the trainers), and the
online SAC that makes the MuJoCo data (online.py). Two tools that look at the engine still live
here, diagnostics.py and true_error_probe.py, until a change moves their stages' keys anyway
(docs/architecture.md, "The house"); the others are in ``domain_pipe.probes``."""
