"""Errors raised by the pipeline (case folders, configuration, stages)."""


class ConfigError(ValueError):
    """A case file or ``--set`` override that is missing, misspelt or out of range."""
