"""Configuration: the PRT shader-header language and scene files."""
