"""One module per pipeline stage, each with a pure-ish ``run(...)`` the CLI forwards to."""
