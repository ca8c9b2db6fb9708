"""Plotting helpers (matplotlib, no pyplot state)."""
