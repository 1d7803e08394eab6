"""Observable dictionaries that lift a state into the Koopman space."""
