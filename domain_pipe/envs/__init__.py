"""The true environments: the env-facts registry, termination functions, the toy MDP,
``make_env``."""
