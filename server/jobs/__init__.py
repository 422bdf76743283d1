"""Jobs: their parameters, states, store, executor and supervisor."""
