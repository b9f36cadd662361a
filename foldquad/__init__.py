"""Shared airframe model (config, geometry, allocation) and the `foldquad` command."""
