"""The learned dynamics (docs/design.md §4): Gaussian ensemble, its fit, model rollouts."""
