"""Subcommands of ``mesh-mcl``; each module exposes ``register(subparsers)``."""
