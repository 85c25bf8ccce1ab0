"""Datasets: the transition batch type, readers and writers, validation, the toy MDP, scores."""
