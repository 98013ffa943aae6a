"""A run's configuration (presets, --set / --env-set rules), the run-directory format, and model files."""
