"""The ``diffav`` command."""
