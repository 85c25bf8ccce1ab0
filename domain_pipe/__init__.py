"""domain-pipe: DOMAIN (mildly conservative model-based offline RL) as a content-hashed pipeline."""

__version__ = "0.1.0"
