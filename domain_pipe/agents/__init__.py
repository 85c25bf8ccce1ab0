"""One SAC-based engine: online SAC for dataset generation; DOMAIN / COMBO / MOPO extend its
hooks."""
