"""Fuzz tests of the CLI inputs."""
