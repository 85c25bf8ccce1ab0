"""Tools that look at the engine's results without being part of its update: the observation
attacks of Fig. 8 and the behaviour-cloning policy of Fig. 4's model-error measure."""
